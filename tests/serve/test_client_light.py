"""The robot-side client must not need torch (a robot computer may not have it)."""

import subprocess
import sys


def test_client_imports_without_torch():
    code = "import sys, isp.client; assert 'torch' not in sys.modules, sorted(m for m in sys.modules if m.startswith('torch'))[:3]"
    subprocess.run([sys.executable, "-c", code], check=True)
