"""canfftune: identify a servo feed axis over CANopen and tune its feedforward gains.

The packages are layers; imports only point down (tests/test_architecture.py checks it)::

    cli/        one module per command; the only place that prints or exits
    workflow/   tune run, machine, scan, backup/restore, rollback, report
    motion/     the MotionPath protocol; program table + recorder; CSP over PDOs
    drive/      objects, CiA 402, DriveUnits, program table + recorder objects
    bus/        python-can / canopen set-up, the one SDO exchange policy, the clock
    config/     profile, [csp], machine files (one TOML table reader); traces/: trace files
    planning/   S-curves and programs (pure);  identify/: the fit and SI gains (pure)
    errors.py   the one exception tree
"""
