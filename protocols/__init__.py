"""Wire protocols shared by the daemon, the emulator and the simulator: data plus pure codecs.

- ``protocols.can_codec``: the EMA's CAN frames (``ema.dbc``), end-to-end protection, the
  receiver's validator and a ``candump -L`` writer.
- ``protocols.mavlink_codec``: the ``uavbrake.xml`` dialect, the standard messages consumed,
  a parser with MAVLink 2 signing.
- ``protocols.mcap_log``: the MCAP log schema, a non-blocking writer and a recovering reader.
- ``protocols.bench``: codec and logging costs.

Every decode failure raises ``ProtocolError`` and nothing else.
"""

from protocols.errors import ProtocolError

__all__ = ["ProtocolError"]
