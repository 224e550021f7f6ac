"""The export package as a whole."""

from __future__ import annotations

import subprocess
import sys


def test_export_module_stays_in_the_data_wing() -> None:
    code = (
        "import sys, rehearsal_data.data.export; "
        "print([m for m in sys.modules if m.startswith(('rehearsal_data.sim', "
        "'rehearsal_data.train', 'cli'))])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
