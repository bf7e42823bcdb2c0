"""Monte Carlo campaigns on Dask (``uavbrake campaign``): ``spec.py`` (a campaign's TOML and the
draws it defines), ``run.py`` (landings as Dask tasks, rows to Parquet as they finish, resume)
and ``report.py`` (``report.md`` and ``report.html`` from ``results.parquet``).

May import: ``plant_emulator`` (each landing is a lockstep ``simulate``), ``service.config``,
``service.core`` and ``protocols``; not the harness, the analysis or the lockstep reports."""
