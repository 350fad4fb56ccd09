"""The wheel: what it carries, and that a regular (non-editable) install of it runs with the runtime alone.

The wheel is built (setuptools, in pip's isolated build environment: it needs
the package index) from a copy of the source tree, so the checkout gets no
``build/``, and installed without dependencies into a fresh virtual
environment that borrows this environment's packages through a ``.pth``
line.  In that environment an import hook refuses the modules of the
``derive`` and ``dev`` extras (and SciPy), so the runtime's commands are
shown to need only the runtime dependencies, and they run from a directory
outside the repository with ``HOME`` in a temporary directory, so the
default compile cache (``~/.cache/amv_codegen``) is a fresh one.
"""

from __future__ import annotations

import json
import os
import shutil
import site
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from amv_codegen import sim
from amv_codegen.runtime import model as runtime_model
from amv_codegen.runtime.model import BUNDLED_MODEL, default_model_dir, load_model

ROOT = Path(__file__).resolve().parents[1]

#: Top-level modules of the packages the runtime must not need: the ``derive``, ``dev`` and ``sweep`` extras'
#: (sympy, jinja2, pytest, pin, mujoco, hypothesis, pyyaml; dask, xarray, zarr, pyarrow) and SciPy, which nothing
#: needs any more.
NOT_RUNTIME = ("sympy", "jinja2", "pytest", "_pytest", "pinocchio", "mujoco", "hypothesis", "yaml", "scipy",
               # the `sweep` extra's
               "dask", "distributed", "xarray", "zarr", "pyarrow")

#: Installed in the fresh environment, imported by a ``.pth`` line at start-up: refuses the modules
#: named in ``$AMV_TEST_BLOCK`` (comma-separated), so that a runtime command needing one fails.
BLOCKER = '''
import os, sys
class _Refuse:
    blocked = frozenset(filter(None, os.environ.get("AMV_TEST_BLOCK", "").split(",")))
    @classmethod
    def find_spec(cls, name, path=None, target=None):
        if name.partition(".")[0] in cls.blocked:
            raise ModuleNotFoundError(f"{name} is not a runtime dependency (blocked by the packaging test)", name=name)
        return None
sys.meta_path.insert(0, _Refuse)
'''


def _tree_copy(dest: Path) -> Path:
    """The source tree without what a build or a run leaves in it; the link to generated/ kept a link."""
    skip = shutil.ignore_patterns(".git", ".venv", "build", "dist", "runs", "__pycache__", "*.egg-info",
                                  ".pytest_cache", ".hypothesis", "*.so", "*.o")
    shutil.copytree(ROOT, dest, symlinks=True, ignore=skip)
    return dest


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel of this tree (built once for the module)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = _tree_copy(tmp / "src")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp / "dist"), str(src)],
                   check=True, capture_output=True, text=True)
    (whl,) = (tmp / "dist").glob("amv_codegen-*.whl")
    return whl


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory) -> dict:
    """A fresh venv with the wheel installed (no dependencies from the index: this environment's, by .pth).

    Returns the venv's ``bin`` directory, its site-packages and the
    environment the commands run with (no ``PYTHONPATH``, ``HOME`` a fresh
    directory, the blocker armed).
    """
    tmp = tmp_path_factory.mktemp("venv")
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, capture_output=True)
    bindir = venv / "bin"
    py = bindir / "python"
    purelib = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                  check=True, capture_output=True, text=True).stdout.strip())
    clean = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV",
                                                              "AMV_CODEGEN_CACHE", "AMV_CODEGEN_GENERATED")}
    # without this checkout on PYTHONPATH: pip would take its egg-info for an installed amv-codegen
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index", "-q",
                    str(wheel)], check=True, capture_output=True, text=True, env=clean)
    # this environment's packages after the venv's own (a path line: its .pth files, editable finders
    # included, are not processed, so this checkout cannot leak in)
    borrowed = [p for p in dict.fromkeys([*site.getsitepackages(), sysconfig.get_paths()["purelib"]]) if Path(p).is_dir()]
    (purelib / "zz_borrowed_packages.pth").write_text("".join(f"{p}\n" for p in borrowed))
    (purelib / "amv_test_blocker.py").write_text(BLOCKER)
    (purelib / "amv_test_blocker.pth").write_text("import amv_test_blocker\n")
    home = tmp / "home"
    home.mkdir()
    env = dict(clean)
    env.update(HOME=str(home), AMV_TEST_BLOCK=",".join(NOT_RUNTIME), PYTHONDONTWRITEBYTECODE="1",
               PATH=os.pathsep.join([str(bindir), env.get("PATH", "")]))
    work = tmp / "elsewhere"  # the commands' working directory, outside the repository
    work.mkdir()
    return {"bin": bindir, "python": py, "purelib": purelib, "env": env, "home": home, "cwd": work}


def _run(installed, *argv, block=True, **kw):
    env = dict(installed["env"])
    if not block:
        env.pop("AMV_TEST_BLOCK")
    return subprocess.run([str(a) for a in argv], cwd=installed["cwd"], env=env, capture_output=True, text=True,
                          timeout=300, **kw)


def _package_files(root: Path) -> dict:
    return {p.relative_to(root).as_posix(): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(root.rglob("*")) if p.is_file() and "__pycache__" not in p.parts}


def test_bundled_model_of_a_checkout_is_generated_through_the_package_link(monkeypatch):
    monkeypatch.delenv("AMV_CODEGEN_GENERATED", raising=False)
    link = ROOT / "src" / "amv_codegen" / "generated"
    assert link.is_symlink() and os.readlink(link) == "../../generated"  # relative: survives a copy or a clone
    assert default_model_dir() == (ROOT / "generated" / BUNDLED_MODEL).resolve()
    assert load_model().directory == ROOT.resolve() / "generated" / BUNDLED_MODEL


def test_missing_bundled_model_names_the_directory_and_the_remedy(monkeypatch, tmp_path):
    monkeypatch.setenv("AMV_CODEGEN_GENERATED", str(tmp_path))
    with pytest.raises(FileNotFoundError, match=f"bundled model not found at {tmp_path / BUNDLED_MODEL}: run `make derive`"):
        load_model()
    monkeypatch.delenv("AMV_CODEGEN_GENERATED")
    stand_in = tmp_path / "generated"  # what a checkout without symbolic links has: a file holding the target
    stand_in.write_text("../../generated")
    monkeypatch.setattr(runtime_model, "BUNDLED_DIR", stand_in)
    with pytest.raises(FileNotFoundError, match="link src/amv_codegen/generated -> ../../generated is missing"):
        load_model()


def test_wheel_holds_the_runtime_c_the_templates_the_generator_and_the_bundled_models(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    wanted = {f"amv_codegen/runtime/csrc/{p.name}" for p in (ROOT / "src/amv_codegen/runtime/csrc").glob("*.c")}
    wanted |= {f"amv_codegen/models/{p.name}" for p in (ROOT / "src/amv_codegen/models").glob("*.toml")}
    wanted |= {p.relative_to(ROOT / "src").as_posix() for p in (ROOT / "src/amv_codegen").rglob("*.py")}
    # the URDF a bundled model refers to, with its licence and provenance
    wanted |= {p.relative_to(ROOT / "src").as_posix() for p in (ROOT / "src/amv_codegen/models").glob("*/*") if p.is_file()}
    wanted |= {p.relative_to(ROOT / "src").as_posix() for p in (ROOT / "src/amv_codegen/models").glob("*/meshes/*")}
    assert "amv_codegen/models/borinot/borinot_flying_arm_2.urdf" in wanted
    assert "amv_codegen/models/borinot/meshes/borinot__base_link.stl" in wanted
    # the replay page's player and the vendored three.js with its licence, inlined into every replay.html
    wanted |= {p.relative_to(ROOT / "src").as_posix() for d in ("assets", "vendor/three")
               for p in (ROOT / "src/amv_codegen/replay" / d).iterdir()}
    assert "amv_codegen/replay/vendor/three/LICENSE" in wanted
    wanted |= {p.relative_to(ROOT).as_posix() for p in (ROOT / "derive").rglob("*") if p.suffix in (".py", ".j2")}
    models = sorted(p.parent for p in (ROOT / "generated").glob("*/MANIFEST.json") if not p.parent.name.startswith("."))
    assert BUNDLED_MODEL in [m.name for m in models]
    for m in models:  # every file a model's MANIFEST lists, and the MANIFEST itself
        listed = json.loads((m / "MANIFEST.json").read_text())["files"]
        wanted |= {f"amv_codegen/generated/{m.name}/{rel}" for rel in [*listed, "MANIFEST.json"]}
    assert sorted(wanted - names) == []
    entry_points = next(n for n in names if n.endswith("entry_points.txt"))
    text = zipfile.ZipFile(wheel).read(entry_points).decode()
    for script in ("amv-derive", "amv-sim", "amv-stability", "amv-tune", "amv-sweep", "amv-replay"):
        assert f"{script} = " in text


def test_installed_wheel_runs_the_bundled_model_outside_the_repository_with_the_runtime_only(installed):
    purelib, py = installed["purelib"], installed["python"]
    where = _run(installed, py, "-c", "import amv_codegen, derive; from amv_codegen.runtime.model import "
                 "default_model_dir, verified_manifest; d = default_model_dir(); verified_manifest(d); "
                 "print(amv_codegen.__file__); print(derive.__file__); print(d)")
    assert where.returncode == 0, where.stderr
    pkg_file, derive_file, model_dir = (Path(s) for s in where.stdout.split("\n")[:3])
    for p in (pkg_file, derive_file, model_dir):  # the installed copy, not this checkout
        assert p.is_relative_to(purelib), p
    assert model_dir == purelib / "amv_codegen" / "generated" / BUNDLED_MODEL
    before = _package_files(purelib / "amv_codegen")

    # the API: the same trajectory as this checkout's (the same generated C, compiled afresh)
    api = _run(installed, py, "-c", "import json; from amv_codegen import sim; r = sim.run(duration=1); "
               "print(json.dumps([r.status, r.chi[-1].tolist()]))")
    assert api.returncode == 0, api.stderr
    here = sim.run(duration=1)
    assert json.loads(api.stdout.splitlines()[-1]) == [here.status, here.chi[-1].tolist()]

    cli = _run(installed, installed["bin"] / "amv-sim", "--duration", "1", "--out", "run")
    assert cli.returncode == 0, cli.stderr
    assert f"on model '{BUNDLED_MODEL}'" in cli.stdout
    assert json.loads((installed["cwd"] / "run" / "summary.json").read_text())["status"] == "ok"
    assert not (installed["cwd"] / "run" / "INCOMPLETE").exists()
    # its replay page, three.js inlined from the package data
    assert (installed["cwd"] / "run" / "replay.html").stat().st_size > 700_000

    stab = _run(installed, installed["bin"] / "amv-stability", "--duration", "1", "--no-plot", "--quiet",
                "--out", "stability")
    assert stab.returncode == 0, stab.stderr
    assert (installed["cwd"] / "stability" / "stability.json").is_file()

    # every module of the runtime imports without the extras (tune's included)
    mods = _run(installed, py, "-c", "import pkgutil, importlib, amv_codegen; [importlib.import_module(m.name) for m "
                "in pkgutil.walk_packages(amv_codegen.__path__, 'amv_codegen.') if not m.name.endswith('__main__')]")
    assert mods.returncode == 0, mods.stderr
    tune = _run(installed, installed["bin"] / "amv-tune", "--help")
    assert tune.returncode == 0, tune.stderr

    # a bundled model by name, from a directory that has no generated/ of its own
    named = _run(installed, installed["bin"] / "amv-sim", "--model", "borinot", "--duration", "5", "--no-plots",
                 "--no-replay", "--out", "run-borinot")
    assert named.returncode == 0, named.stderr
    assert "on model 'borinot'" in named.stdout
    assert json.loads((installed["cwd"] / "run-borinot" / "summary.json").read_text())["status"] == "ok"

    # derive without its extra: one line naming the extra, exit 1, nothing written
    model_file = ROOT / "src" / "amv_codegen" / "models" / f"{BUNDLED_MODEL}.toml"
    derive = _run(installed, installed["bin"] / "amv-derive", model_file, "--out", "derived")
    assert derive.returncode == 1, derive.stderr
    assert len(derive.stderr.strip().splitlines()) == 1, derive.stderr
    assert "pip install 'amv-codegen[derive]'" in derive.stderr and "sympy" in derive.stderr
    assert not (installed["cwd"] / "derived").exists()

    # a sweep without its extra: one line naming the extra, exit 1, no output directory
    spec = installed["cwd"] / "sweep.toml"
    spec.write_text('[sweep]\nduration = 0.1\n[[parameter]]\npath = "payload.mass"\nvalues = [0.0, 0.1]\n')
    sweep = _run(installed, installed["bin"] / "amv-sweep", spec, "--out", "sweep-out")
    assert sweep.returncode == 1, sweep.stderr
    assert len(sweep.stderr.strip().splitlines()) == 1 and "pip install 'amv-codegen[sweep]'" in sweep.stderr
    assert not (installed["cwd"] / "sweep-out").exists()

    # the compiled libraries went to the default cache under HOME, nothing was written into the package
    assert any((installed["home"] / ".cache" / "amv_codegen").rglob("*.so"))
    assert _package_files(purelib / "amv_codegen") == before


def test_installed_blocker_refuses_the_extras(installed):
    """The check above means something: under the hook, SymPy (derive's) cannot be imported."""
    res = _run(installed, installed["python"], "-c", "import sympy")
    assert res.returncode != 0 and "not a runtime dependency" in res.stderr


def test_installed_derive_runs_outside_the_repository_with_its_extra(installed):
    res = _run(installed, installed["bin"] / "amv-derive", "--help", block=False)
    assert res.returncode == 0, res.stderr
    assert "usage" in res.stdout.lower()
    mod = _run(installed, installed["python"], "-m", "derive", "--help", block=False)
    assert mod.returncode == 0, mod.stderr


def test_a_bare_name_loads_the_bundled_model_of_that_name_from_any_directory(monkeypatch, tmp_path):
    monkeypatch.delenv("AMV_CODEGEN_GENERATED", raising=False)
    monkeypatch.chdir(tmp_path)  # no generated/ here: the name resolves inside the package
    m = load_model("borinot")
    assert m.name == "borinot" and m.directory == (ROOT / "generated" / "borinot").resolve()
    assert runtime_model.bundled_models() == ["borinot", "pelican_2dof", "pelican_2dof_quadx"]


def test_an_existing_directory_wins_over_a_bundled_name(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "borinot").mkdir()  # a local directory of that name is what the user means, and it holds no model
    with pytest.raises(FileNotFoundError, match="no MANIFEST.json here"):
        load_model("borinot")


def test_an_unknown_bare_name_lists_the_bundled_models(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(FileNotFoundError, match=r"nope: no such directory and no bundled model of that name "
                                                r"\(bundled: borinot, pelican_2dof, pelican_2dof_quadx\)"):
        load_model("nope")
