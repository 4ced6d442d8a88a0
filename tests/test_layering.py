"""The pure layers import without the I/O stack (house-style rule 1)."""

import subprocess
import sys


def test_pure_layers_do_not_import_io_libraries():
    code = (
        "import sys\n"
        "for name in ('can', 'mcap', 'matplotlib', 'pandas', 'cantools', 'tqdm'):\n"
        "    sys.modules[name] = None\n"
        "import hisrig, hisrig.model, hisrig.model.modes, hisrig.model.ride, hisrig.model.lumped\n"
        "import importlib, importlib.util\n"
        "for mod in ('hisrig.identification', 'hisrig.sim'):\n"
        "    if importlib.util.find_spec(mod) is not None:\n"
        "        importlib.import_module(mod)\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"
