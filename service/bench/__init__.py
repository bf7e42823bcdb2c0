"""``uavbrake bench``: ``registry.py`` maps each section name to its function ``run(quick) ->
dict``, one module per benchmark: ``plant`` (``plant_realtime``), ``controller``
(``controller_step``), ``analysis``, ``service``, ``soak``, ``demo``, ``surfaces`` (also
``model-error``), ``sensor_rates`` (``sensor-rates``), ``campaign``; ``protocols`` is
``protocols.bench``, beside its codecs.

May import: every package below the command line (the harness, campaigns, analysis, the daemon,
the emulator and what they stand on); only ``service.app`` imports it."""
