"""Post-flight analysis, from a log alone: ``trace.py`` (an MCAP log as arrays, ``LogTrace``),
``log_import.py`` (the other logs people have: ``.tlog``, ``candump -L``), ``analyze.py``
(``uavbrake analyze``: metrics, health, the report), ``plots.py`` (its PNGs) and ``replay.py``
(``uavbrake replay``: a logged landing through a controller).

May import: ``plant_emulator`` (the oracle stop and the plant's parameters a log records),
``service.config``, ``service.core`` and ``protocols``. Never the daemon or the harness: an
analysis runs on a laptop after the flight, with no bus and no service."""
