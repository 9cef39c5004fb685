"""The simulated servo feed drive behind canfftune's tests (import name ``canfftune_sim``).

Physics and drive logic only; the CANopen side lives in :mod:`canfftune_sim.node`. This package
never imports :mod:`canfftune`: it has its own scaling code, read from the profile's ``[sim]``
table, so a scaling bug in the tool cannot cancel itself out.

- :class:`SimConfig` / :func:`load_sim_config`: the simulated hardware (``sim/config.py``)
- :class:`Plant`: current loop + mechanics + encoder, exact per-cycle integration (``sim/plant.py``)
- :class:`Controller`: the drive's PID + feedforward at Fs (``sim/controller.py``)
- :class:`SimAxis`: both together, the interface the node calls (``sim/axis.py``)
"""

from .axis import SimAxis
from .config import SimConfig, load_sim_config, sim_config_from_dict
from .controller import Controller
from .plant import Plant

__all__ = [
    "Controller",
    "Plant",
    "SimAxis",
    "SimConfig",
    "load_sim_config",
    "sim_config_from_dict",
]
