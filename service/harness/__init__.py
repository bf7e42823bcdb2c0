"""The service wired to the emulator: ``in_process.py`` (one landing in this process, threads or
virtual time: ``run_landing``), ``processes.py`` (the service and the emulator as ``uavbrake``
processes on real buses), ``runner.py`` (``uavbrake demo`` and ``uavbrake emulator``) and
``namespaces.py`` (private network and mount namespaces for runs that must not touch the host).

May import: ``service.analysis`` (the demo analyses its own log), the daemon, ``plant_emulator``
and what they stand on. Only ``service.app`` and ``service.bench`` import it (and the tests)."""
