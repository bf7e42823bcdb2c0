"""What the lockstep simulator writes besides its metrics: ``paper_report.py`` (``uavbrake report
paper``, the paper reproduction's figures and tables) and ``sim_log.py`` (``uavbrake sim --log``,
a simulated landing as an MCAP log in the daemon's schema).

May import: ``plant_emulator``, ``service.config``, ``service.core`` and ``protocols``; not the
harness, the campaigns or the analysis."""
