"""The wheel carries what the runtime and the generator read at run time (C sources, templates, models)."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_wheel_holds_the_runtime_c_the_templates_and_the_generator(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path),
                    str(ROOT)], check=True, capture_output=True, text=True)
    (wheel,) = tmp_path.glob("amv_codegen-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    wanted = {f"amv_codegen/runtime/csrc/{p.name}" for p in (ROOT / "src/amv_codegen/runtime/csrc").glob("*.c")}
    wanted |= {f"amv_codegen/models/{p.name}" for p in (ROOT / "src/amv_codegen/models").glob("*.toml")}
    # the URDF a bundled model refers to, with its licence and provenance
    wanted |= {p.relative_to(ROOT / "src").as_posix() for p in (ROOT / "src/amv_codegen/models").glob("*/*") if p.is_file()}
    assert "amv_codegen/models/borinot/borinot_flying_arm_2.urdf" in wanted
    wanted |= {p.relative_to(ROOT).as_posix() for p in (ROOT / "derive").rglob("*") if p.suffix in (".py", ".j2")}
    assert wanted - names == set()
    entry_points = next(n for n in names if n.endswith("entry_points.txt"))
    text = zipfile.ZipFile(wheel).read(entry_points).decode()
    for script in ("amv-derive", "amv-sim", "amv-stability", "amv-tune"):
        assert f"{script} = " in text
