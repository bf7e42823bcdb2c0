"""Generate ``protocols/generated/uavbrake.py`` from ``protocols/uavbrake.xml`` with mavgen.

Run ``python -m protocols.regenerate`` after editing the dialect and commit the result. The
module is generated ahead of time, never at run time: run-time generation writes into
site-packages, which a hardened service (``ProtectSystem=strict``) cannot do.
``common.xml``, ``standard.xml`` and ``minimal.xml`` next to the dialect are verbatim copies
from pymavlink 2.4.50, so the generated file changes only when someone changes them.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

from pymavlink.generator import mavgen

from protocols.errors import ProtocolError

PACKAGE_DIR = Path(__file__).resolve().parent
DIALECT_XML = PACKAGE_DIR / "uavbrake.xml"
GENERATED_MODULE = PACKAGE_DIR / "generated" / "uavbrake.py"


def generate(output: Path = GENERATED_MODULE, dialect_xml: Path = DIALECT_XML) -> None:
    """Write the Python 3, MAVLink 2 module of ``dialect_xml`` to ``output``.

    ProtocolError if mavgen rejects the XML (it validates against its schema)."""
    opts = mavgen.Opts(str(output), wire_protocol="2.0", language="Python3", validate=True)
    # mavgen prints its progress; keep the command quiet unless it fails.
    log = io.StringIO()
    with contextlib.redirect_stdout(log):
        ok = mavgen.mavgen(opts, [str(dialect_xml)])
    if not ok or not output.exists():
        raise ProtocolError(f"mavgen failed on {dialect_xml}:\n{log.getvalue()}")


if __name__ == "__main__":
    generate()
    print(f"wrote {GENERATED_MODULE}")
