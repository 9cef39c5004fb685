"""What the tool does with a drive: a tune run step by step (:mod:`.run`, checks in
:mod:`.checks`, identification in :mod:`.analysis`, rollback in :mod:`.rollback`), a machine
(:mod:`.machine`), a scan (:mod:`.scan`), backups and restore (:mod:`.backup`), reports
(:mod:`.report`, :mod:`.documents`) and what Ctrl-C does meanwhile (:mod:`.interrupts`).
Prints nothing: the command line decides how things look."""
