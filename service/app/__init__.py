"""The two process entries, and nothing else: ``cli.py`` (the ``uavbrake`` command: it parses,
then imports the package that does the work, lazily) and ``service_main.py`` (the daemon's
process, ``uavbrake service``).

May import: every package below it. ``service_main`` imports only the daemon and what the daemon
stands on: no analysis, campaign, bench, harness, lockstep or ``plant_emulator`` code, so that a
restarted service resumes braking after the fewest imports (import-linter holds both rules,
``[tool.importlinter]`` in ``pyproject.toml``)."""
