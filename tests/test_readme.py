"""The README's "Scripting with hisrig" example runs as written and prints what it says."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _scripting_example() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## Scripting with hisrig", 1)
    assert len(section) == 2, "README.md has no 'Scripting with hisrig' section"
    blocks = re.findall(r"```python\n(.*?)```", section[1].split("\n## ", 1)[0], re.DOTALL)
    assert len(blocks) == 1, f"expected one python block in the section, found {len(blocks)}"
    return blocks[0]


def test_public_names_of_the_example_are_listed_in_all():
    import hisrig.drivers
    import hisrig.identification
    import hisrig.io
    import hisrig.model

    code = _scripting_example()
    for module in (hisrig.drivers, hisrig.identification, hisrig.io, hisrig.model):
        m = re.search(rf"from {module.__name__} import ([\w, ]+)", code)
        assert m is not None, f"the example imports nothing from {module.__name__}"
        for name in m.group(1).split(","):
            assert name.strip() in module.__all__, f"{module.__name__}.{name.strip()} is not in __all__"
    for name in ("ActuatorCommander", "SensorStream", "RecordingSession", "ActuatorLimits"):
        assert name in hisrig.drivers.__all__
        assert getattr(hisrig.drivers, name).__name__ == name


@pytest.mark.timeout(600)
def test_readme_scripting_example_runs(tmp_path: Path) -> None:
    script = tmp_path / "example.py"
    script.write_text(_scripting_example(), encoding="utf-8")
    out = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, check=False, timeout=540
    )
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0].startswith("RIG_") and "road_left" in lines[0], out.stdout
    assert "pad at 2.00 mm" in lines, out.stdout
    assert re.fullmatch(r"\d+ frames, 0 lost", lines[2]), out.stdout
    modes = {line.split()[0]: line for line in lines[3:]}
    assert set(modes) == {"bounce", "roll"}, out.stdout
    for line in modes.values():
        f_n, lo, hi = (float(x) for x in re.search(r"f_n ([\d.]+) Hz \[([\d.]+), ([\d.]+)\]", line).groups())
        assert lo <= f_n <= hi, line
    assert (tmp_path / "decay.mcap").stat().st_size > 0
