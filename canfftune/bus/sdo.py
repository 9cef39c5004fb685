"""The one SDO exchange policy: every SDO the tool sends, and every other canopen call that can
lose a frame (NMT, PDO mapping), goes through :class:`SdoClient`.

What is retried, and what is not (a lost frame must never make the tool do something twice that
is not safe twice):

- an expedited read or write (every numeric object) is its own request/response exchange; the
  answer must name the object asked for (a late or duplicated answer to an earlier request is
  skipped, which canopen's client does not do for writes), and a lost request or answer is sent
  again: reading twice and writing the same value twice are harmless;
- a block transfer (program table, recorder data) recovers lost segments and acknowledgements
  itself (:mod:`.block`); one that fails anyway (a lost end frame, a CRC mismatch, an abort for
  a transport reason: toggle, sequence, block size, CRC, protocol timeout) is restarted whole,
  after an abort frame so that the server drops the half transfer; when every attempt fails,
  the node's DOMAINs go by segmented transfer (canopen's client) from then on;
- a frame the CAN adapter could not send is sent again;
- an exchange that is not safe twice (``idempotent=False``) is sent once; with ``took_effect`` it
  is sent again after a lost answer only if ``took_effect()`` says it did not happen;
- an abort for any other reason (the drive refuses) is not retried.

canopen and python-can errors become :mod:`canfftune.errors` exceptions naming what was asked:
:class:`~canfftune.errors.SdoAbort` (with the CiA 301 text from canopen's table),
:class:`~canfftune.errors.DriveTimeout`, :class:`~canfftune.errors.BusError`.

One read with the policy::

    sdo = SdoClient(node, timeout_s=0.5, retries=2)
    data = sdo.upload(0x6041, 0, "reading statusword (0x6041:0)")
"""

from __future__ import annotations

import queue
import struct
from collections.abc import Callable
from typing import Any, TypeVar, cast

import can
import canopen
from canopen.sdo.constants import (
    EXPEDITED,
    REQUEST_ABORTED,
    REQUEST_DOWNLOAD,
    REQUEST_UPLOAD,
    RESPONSE_ABORTED,
    RESPONSE_DOWNLOAD,
    RESPONSE_UPLOAD,
    SDO_STRUCT,
    SIZE_SPECIFIED,
)
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from ..errors import BusError, DriveTimeout, SdoAbort
from .block import BlockClient
from .clock import MONOTONIC, Clock, ClockQueue

T = TypeVar("T")
#: ``(done, total)`` [bytes] of a block transfer
Progress = Callable[[int, int], None]
#: SDO abort codes that report a transport problem (a lost or mangled frame), not a refusal
TRANSPORT_ABORTS = frozenset(
    {0x05030000, 0x05040000, 0x05040001, 0x05040002, 0x05040003, 0x05040004}
)
#: the block size of a transfer's progress reports [bytes]
BLOCK_CHUNK = 7 * 127
#: a block transfer is started this often before the node's DOMAINs go segmented: a download
#: whose sub-block acknowledgement is lost cannot go on (about one attempt in two of a 60 kB
#: download at 1 % frame loss fails), a restart can
TRANSFER_ATTEMPTS = 10
#: pause before a frame the adapter could not send is sent again [s]
RESEND_PAUSE_S = 0.01


class _NoAnswer(SdoCommunicationError):
    """An expedited request got no answer naming its object in time."""


def _once(fn: Callable[[], T], cleanup: Callable[[], None] | None) -> T:
    """``fn()``; ``cleanup()`` if it raises anything (also KeyboardInterrupt)."""
    try:
        return fn()
    except BaseException:
        if cleanup is not None:
            cleanup()
        raise


class SdoClient:
    """The SDO channel to one node with the exchange policy of the module docstring.

    ``timeout_s`` [s] is how long one request waits for its answer, ``retries`` how often a lost
    exchange is repeated; ``guard`` is called before every try and after every exchange (the drive
    raises there once the node has reset, or one of its watches has an alarm).
    """

    def __init__(
        self,
        node: canopen.RemoteNode,
        timeout_s: float = 0.5,
        retries: int = 2,
        guard: Callable[[], None] | None = None,
        clock: Clock = MONOTONIC,
    ) -> None:
        self.node = node
        self.timeout_s = timeout_s
        self.retries = retries
        self.guard = guard
        self.clock = clock
        #: block transfers to this node kept failing: DOMAINs go segmented from now on
        self.block_failing = False
        self._unsent_abort: bytes | None = None  # see abort_transfer
        #: how often a block transfer is started before the node's DOMAINs go segmented
        self.transfer_attempts = max(TRANSFER_ATTEMPTS, retries + 1)
        node.sdo.RESPONSE_TIMEOUT = timeout_s
        node.sdo.MAX_RETRIES = 1  # one try inside canopen: run() repeats
        # every answer (also to canopen's own segmented and block transfers) is waited for on
        # the clock: a simulated drive answers, or times out, in its own time
        node.sdo.responses = ClockQueue(clock)

    def unjam(self) -> None:
        """A fresh answer queue on the clock where the old one is not ours (canopen replaces a
        queue that holds stale answers) or an interrupt left its lock held
        (:meth:`~canfftune.bus.clock.ClockQueue.jammed`): every later exchange would wait for
        that lock forever."""
        q = self.node.sdo.responses
        if not isinstance(q, ClockQueue) or q.jammed():
            self.node.sdo.responses = ClockQueue(self.clock)

    # --- the policy --------------------------------------------------------------------------
    def run(
        self,
        what: str,
        fn: Callable[[], T],
        *,
        idempotent: bool = True,
        cleanup: Callable[[], None] | None = None,
        took_effect: Callable[[], bool | None] | None = None,
        attempts: int | None = None,
    ) -> T:
        """Run one exchange ``fn`` under the policy; ``what`` names it in errors.

        ``cleanup`` runs after every failed try. ``took_effect`` (for an exchange that is not
        idempotent and returns None) is asked after a lost answer: True (it happened: done),
        False (it did not: send again), None (cannot tell: give up with DriveTimeout).
        ``attempts``: how often an idempotent exchange is tried (default ``retries + 1``).
        """
        tries = self.retries + 1 if attempts is None else attempts
        attempts = tries if (idempotent or took_effect is not None) else 1
        for attempt in range(attempts):
            last = attempt + 1 == attempts
            if self.guard is not None:  # also between tries: a lost heartbeat stops a retry
                self.guard()
            try:
                self._send_abort()
                out = _once(fn, cleanup)
            except SdoAbortedError as err:
                if int(err.code) in TRANSPORT_ABORTS and idempotent and not last:
                    continue
                raise self._abort(err, what, attempts if idempotent else 1) from err
            except SdoCommunicationError as err:
                again = None if last else True if idempotent else self._ask(took_effect)
                if again is None:
                    raise self._timeout(err, what, attempt + 1) from err
                if not again:  # a lost answer to what did happen: done
                    return cast(T, None)
                continue
            except can.CanError as err:  # the adapter did not send (or the bus is gone)
                self._resend_or_raise(err, what, attempts, last)
                continue
            if self.guard is not None:
                self.guard()
            return out
        raise BusError(f"{what}: no attempt was made")  # attempts >= 1: never reached

    def _resend_or_raise(self, err: can.CanError, what: str, attempts: int, last: bool) -> None:
        """After a frame the adapter could not send: pause before the next try, or give up."""
        if last:
            tries = f" ({attempts} attempts)" if attempts > 1 else ""
            raise BusError(f"CAN error on {what}{tries}: {err}") from err
        self.clock.sleep_until(self.clock.now() + RESEND_PAUSE_S)

    @staticmethod
    def _ask(took_effect: Callable[[], bool | None] | None) -> bool | None:
        """After a lost answer to an exchange that is not idempotent: True to send it again
        (it did not happen), False if it happened, None to give up (nobody can tell)."""
        if took_effect is None:
            return None
        try:
            done = took_effect()
        except BusError:
            return None
        return None if done is None else not done

    def _abort(self, err: SdoAbortedError, what: str, attempts: int) -> SdoAbort:
        if int(err.code) in TRANSPORT_ABORTS and attempts > 1:
            what += f" ({attempts} attempts: frames lost or mangled on the bus)"
        return SdoAbort(int(err.code), what)

    def _timeout(self, err: SdoCommunicationError, what: str, attempts: int) -> DriveTimeout:
        tries = f" ({attempts} attempts)" if attempts > 1 else ""
        if isinstance(err, _NoAnswer) or str(err) == "No SDO response received":
            return DriveTimeout(
                f"no SDO answer from node {self.node.id} on {what}{tries}; check power, wiring, "
                "node id and bitrate"
            )
        return DriveTimeout(
            f"SDO transfer failed on {what}{tries}: {err}; frames were lost or mangled on the bus"
        )

    # --- expedited transfers -----------------------------------------------------------------
    def _exchange(self, request: bytes, index: int, subindex: int, answer_cs: int) -> bytes:
        """Send one expedited request and wait for the answer naming ``index:subindex`` with
        command specifier ``answer_cs`` (or an abort for it); other answers are skipped."""
        sdo = self.node.sdo
        try:  # answers that came too late for an earlier request
            while True:
                sdo.responses.get_nowait()
        except queue.Empty:
            pass
        sdo.send_request(request)
        clock = self.clock
        deadline = clock.now() + self.timeout_s
        while True:
            left = deadline - clock.now()
            try:
                if left <= 0:
                    raise queue.Empty
                answer = bytes(sdo.responses.get(timeout=left))
            except queue.Empty:
                raise _NoAnswer("no SDO response received") from None
            if len(answer) < 8:
                continue
            command, got_index, got_sub = SDO_STRUCT.unpack_from(answer)
            if (got_index, got_sub) != (index, subindex):
                continue
            if command == RESPONSE_ABORTED:
                raise SdoAbortedError(struct.unpack_from("<L", answer, 4)[0])
            if command & 0xE0 == answer_cs:
                return answer

    def _upload(self, index: int, subindex: int) -> bytes:
        request = SDO_STRUCT.pack(REQUEST_UPLOAD, index, subindex) + bytes(4)
        answer = self._exchange(request, index, subindex, RESPONSE_UPLOAD)
        command = answer[0]
        if not command & EXPEDITED:  # longer than 4 bytes: a segmented upload
            return bytes(self.node.sdo.upload(index, subindex))
        size = 4 - ((command >> 2) & 0x3) if command & SIZE_SPECIFIED else 4
        return answer[4 : 4 + size]

    def _download(self, index: int, subindex: int, data: bytes) -> None:
        if not 0 < len(data) <= 4:
            self.node.sdo.download(index, subindex, data)
            return
        command = REQUEST_DOWNLOAD | EXPEDITED | SIZE_SPECIFIED | ((4 - len(data)) << 2)
        request = SDO_STRUCT.pack(command, index, subindex) + data.ljust(4, b"\0")
        self._exchange(request, index, subindex, RESPONSE_DOWNLOAD)

    def upload(self, index: int, subindex: int, what: str) -> bytes:
        """Read an object's bytes (expedited, or segmented if longer than 4 bytes)."""
        return self.run(what, lambda: self._upload(index, subindex))

    def download(
        self,
        index: int,
        subindex: int,
        data: bytes,
        what: str,
        *,
        idempotent: bool = True,
        took_effect: Callable[[], bool | None] | None = None,
    ) -> None:
        """Write an object's bytes; see :meth:`run` for ``idempotent`` and ``took_effect``."""
        self.run(
            what,
            lambda: self._download(index, subindex, data),
            idempotent=idempotent,
            took_effect=took_effect,
        )

    def call(self, what: str, fn: Callable[[], Any]) -> Any:
        """Another canopen exchange that is safe twice (an NMT command, a PDO mapping saved
        with canopen's own client) under the same policy."""
        return self.run(what, fn)

    # --- block transfers ---------------------------------------------------------------------
    def abort_transfer(self, index: int, subindex: int) -> None:
        """Tell the server to drop a block transfer that failed here (canopen's own abort may
        have been lost, and a server left in a sub-block reads every request as a segment)."""
        frame = SDO_STRUCT.pack(REQUEST_ABORTED, index, subindex) + struct.pack("<L", 0x05040000)
        self._unsent_abort = frame
        self._send_abort()

    def _send_abort(self) -> None:
        """The abort of a failed transfer, if the adapter has not sent it yet (it is sent
        again before the next exchange)."""
        frame = self._unsent_abort
        if frame is None:
            return
        try:
            self.node.sdo.send_request(frame)
        except can.CanError:
            return
        self._unsent_abort = None

    def _transfer(
        self,
        what: str,
        block: Callable[[], T],
        segmented: Callable[[], T],
        cleanup: Callable[[], None],
    ) -> T:
        """A DOMAIN transfer: by block transfer, restarted whole after a transport failure;
        when it keeps failing (every attempt), by segmented transfer from then on for this
        node. A refusal is not retried."""
        if not self.block_failing:
            try:
                return self.run(what, block, cleanup=cleanup, attempts=self.transfer_attempts)
            except (DriveTimeout, SdoAbort) as err:
                if isinstance(err, SdoAbort) and err.code not in TRANSPORT_ABORTS:
                    raise
                self.block_failing = True
        return self.run(f"{what}, segmented", segmented, cleanup=cleanup)

    def _drain(self) -> None:
        """Drop answers left in the queue (canopen's own client would replace the queue)."""
        try:
            while True:
                self.node.sdo.responses.get_nowait()
        except queue.Empty:
            pass

    def block_download(
        self,
        index: int,
        subindex: int,
        data: bytes,
        what: str,
        progress: Progress | None = None,
        attempts: int | None = None,
    ) -> None:
        """Write a DOMAIN by SDO block transfer (:class:`~.block.BlockClient`: lost frames
        recovered where the protocol can, CRC checked by the server); restarted whole on a
        failure it cannot recover, segmented when that keeps failing. ``attempts``: only that
        many block transfers, no segmented one (the caller has another way)."""

        def block() -> None:
            BlockClient(self.node.sdo, self.timeout_s).download(index, subindex, data, progress)

        def segmented() -> None:
            self._drain()
            raw = self.node.sdo.open(
                index, subindex, "wb", buffering=0, size=len(data), block_transfer=False
            )
            view, pos = memoryview(data), 0
            with raw:
                while pos < len(data):  # a raw segmented stream takes up to 7 bytes a call
                    pos += raw.write(view[pos : pos + 7]) or 0
                    if progress and (pos % BLOCK_CHUNK < 7 or pos == len(data)):
                        progress(pos, len(data))

        cleanup = lambda: self.abort_transfer(index, subindex)  # noqa: E731
        if attempts is not None:
            self.run(what, block, cleanup=cleanup, attempts=attempts)
            return
        self._transfer(what, block, segmented, cleanup)

    def block_upload(
        self,
        index: int,
        subindex: int,
        what: str,
        size_hint: int,
        progress: Progress | None = None,
    ) -> bytes:
        """Read a DOMAIN by SDO block transfer (:class:`~.block.BlockClient`: lost frames
        recovered where the protocol can, CRC checked here); restarted whole on a failure it
        cannot recover, segmented when that keeps failing. ``size_hint`` [bytes] scales
        ``progress``."""

        def block() -> bytes:
            return BlockClient(self.node.sdo, self.timeout_s).upload(index, subindex, progress)

        def segmented() -> bytes:
            self._drain()
            out = bytearray()
            with self.node.sdo.open(index, subindex, "rb", block_transfer=False) as f:
                while chunk := f.read(BLOCK_CHUNK):
                    out += chunk
                    if progress:
                        progress(len(out), max(size_hint, len(out)))
            return bytes(out)

        return self._transfer(what, block, segmented, lambda: self.abort_transfer(index, subindex))
