"""The generated model at run time: ``load_model()`` and :class:`Model`.

A model directory is what ``python -m derive MODEL.toml --out DIR`` writes
(``DIR/<name>/``: C sources, ``.casadi`` files, ``MANIFEST.json`` and a copy
of the model file).  The runtime sizes its buffers and picks its symbols
from ``MANIFEST.json``, so :func:`verified_manifest` checks the directory
against it and against the current contract before anything is compiled or
bound.  No SymPy here.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
from pathlib import Path, PurePosixPath

import numpy as np

from amv_codegen.contract import names
from amv_codegen.contract.actuators import actuator_for, rotors_for
from amv_codegen.contract.digest import contract_digest
from amv_codegen.contract.signatures import expected_signatures, inertial_count
from amv_codegen.runtime.freeflyer import FreeFlyerView
from amv_codegen.runtime.compiled import CasadiFunction, bind_c_function, compile_library, find_compiler, warn_no_compiler
from amv_codegen.spec.model import ModelFileError, ModelSpec, load_model_spec
from amv_codegen.spec.files import TABLE_FILE_LIMIT, InputFileError, read_input

__all__ = ["load_model", "Model", "GeneratedModelError", "verified_manifest", "default_model_dir", "bundled_models", "BUNDLED_MODEL",
           "BUNDLED_DIR"]

BUNDLED_MODEL = "pelican_2dof"


#: The bundled models, inside the package: ``amv_codegen/generated/<model>/``.  In a checkout
#: (and an editable install) ``src/amv_codegen/generated`` is a symbolic link to the
#: repository's ``generated/``, where ``make derive`` writes; a wheel carries a copy (package
#: data), so one path serves both layouts.
BUNDLED_DIR = Path(__file__).resolve().parent.parent / "generated"


def default_model_dir() -> Path:
    """The bundled benchmark, ``amv_codegen/generated/pelican_2dof`` (override the root with ``$AMV_CODEGEN_GENERATED``).

    In a checkout that is the repository's ``generated/pelican_2dof`` (through
    the link ``src/amv_codegen/generated``), returned resolved so that
    messages name the directory ``make derive`` writes; in a regular install
    it is the copy inside the installed package.
    """
    root = os.environ.get("AMV_CODEGEN_GENERATED")
    return (Path(root) if root else BUNDLED_DIR.resolve()) / BUNDLED_MODEL


def bundled_models() -> list[str]:
    """The names of the bundled models (``amv_codegen/generated/<name>/`` with a ``MANIFEST.json``), sorted."""
    root = os.environ.get("AMV_CODEGEN_GENERATED")
    base = Path(root) if root else BUNDLED_DIR.resolve()
    return sorted(p.parent.name for p in base.glob("*/MANIFEST.json") if not p.parent.name.startswith("."))


def _bundled(name: str) -> Path:
    """The bundled model called ``name`` (a bare name that is no existing directory: ``load_model("borinot")``)."""
    root = os.environ.get("AMV_CODEGEN_GENERATED")
    d = (Path(root) if root else BUNDLED_DIR.resolve()) / name
    if not name.startswith(".") and (d / "MANIFEST.json").exists():
        return d
    known = ", ".join(bundled_models()) or "none"
    raise FileNotFoundError(f"{name}: no such directory and no bundled model of that name (bundled: {known})")


def _resolve(path: str | Path | None) -> Path:
    if path is None:
        d = default_model_dir()
        if not (d / "MANIFEST.json").exists():
            hint = ("the link src/amv_codegen/generated -> ../../generated is missing or not a link (a checkout "
                    "without symbolic links?)" if BUNDLED_DIR.is_file() else "run `make derive`")
            raise FileNotFoundError(f"bundled model not found at {d}: {hint}")
        return d
    d = Path(path)
    if len(d.parts) == 1 and d.name not in (".", "..") and not d.exists():
        return _bundled(d.name)
    if (d / "MANIFEST.json").exists():
        return d
    # Hidden directories are derive's temporary builds and moved-aside copies (``.<name>.tmp-*``,
    # ``.<name>.old-*``): never a model to load, and they must not make a single model ambiguous.
    subs = sorted(p.parent for p in d.glob("*/MANIFEST.json") if not p.parent.name.startswith("."))
    if len(subs) == 1:
        return subs[0]
    if not subs:
        raise FileNotFoundError(f"{d}: no MANIFEST.json here or in a subdirectory; is it a directory written by `make derive`?")
    raise ValueError(f"{d} holds several models ({', '.join(p.name for p in subs)}); pass one of them")


class GeneratedModelError(ValueError):
    """A generated model directory that does not match its ``MANIFEST.json`` or the current contract.

    The message is one line: the directory, what is wrong, and the command that regenerates it.
    """


#: MANIFEST keys the runtime reads.
_REQUIRED_KEYS = ("model", "source", "source_sha256", "nq", "n_joints", "joints", "parametric_inertia", "trig_index",
                  "functions", "contract_digest", "files")
#: The integrity records (format 1 of :mod:`amv_codegen.contract.digest`): lacking only these means an older derive.
_INTEGRITY_KEYS = ("contract_digest", "files")

#: resolved directory -> (stats of the listed files, MANIFEST bytes) of the directories verified in this process:
#: ``sim.run()`` loads its model on every call, and an unchanged directory is not hashed again.
_VERIFIED: dict = {}


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _refuse(d: Path, what: str, m=None) -> GeneratedModelError:
    src = m.get("source") if isinstance(m, dict) else None
    src = src if isinstance(src, str) and src else "MODEL.toml"
    return GeneratedModelError(f"{d}: {what}; regenerate with `python -m derive {src} --out {d.parent}`")


def _files_key(d: Path, files) -> tuple | None:
    """``(size, mtime_ns, ctime_ns)`` of every listed file; None when one is missing (then nothing is cached).

    The ctime is in the key too: it changes on every write and, unlike the
    mtime, cannot be set back (``touch -r``, ``cp -p``).
    """
    base = os.fspath(d)  # os.path on strings: a Path per file would cost more than the stat
    out = []
    try:
        for rel in files:
            st = os.stat(os.path.join(base, rel))
            out.append((st.st_size, st.st_mtime_ns, st.st_ctime_ns))
    except OSError:
        return None
    return tuple(out)


def _is_entry(e) -> bool:
    """A function entry with the members the runtime reads, names as strings."""
    return (isinstance(e, dict) and isinstance(e.get("name"), str) and isinstance(e.get("symbol"), str)
            and all(isinstance(e.get(k), list) and all(isinstance(a, dict) and isinstance(a.get("name"), str)
                                                       and "shape" in a for a in e[k])
                    for k in ("inputs", "outputs")))


def _check_structure(d: Path, m) -> None:
    """The MANIFEST has the keys and types the runtime indexes, so a bad one is refused rather than a KeyError."""
    if not isinstance(m, dict):
        raise _refuse(d, "MANIFEST.json is not a JSON object")
    missing = [k for k in _REQUIRED_KEYS if k not in m]
    if missing:
        old = " (written by an older derive: the generation is stale)" if set(missing) <= set(_INTEGRITY_KEYS) else ""
        raise _refuse(d, f"MANIFEST.json lacks {', '.join(missing)}{old}", m)
    files = m["files"]
    if not (isinstance(files, dict) and all(isinstance(v, str) for v in files.values())):
        raise _refuse(d, "MANIFEST.json 'files' is not an object of path: sha256", m)
    for rel in files:
        p = PurePosixPath(rel)
        if not rel or p.is_absolute() or ".." in p.parts or "\\" in rel:
            raise _refuse(d, f"MANIFEST.json 'files' lists {rel!r}, not a path inside the model directory", m)
    if not (isinstance(m["functions"], list) and all(_is_entry(e) for e in m["functions"])):
        raise _refuse(d, "MANIFEST.json 'functions' is not a list of {name, symbol, inputs, outputs}", m)
    for k, t in (("model", str), ("nq", int), ("n_joints", int)):
        if type(m[k]) is not t:
            raise _refuse(d, f"MANIFEST.json {k!r} = {m[k]!r} is not a{'n integer' if t is int else ' string'}", m)


def _check_files(d: Path, m: dict) -> None:
    """model.toml is the file derive read; every file the runtime reads is listed; every listed file is intact."""
    files = m["files"]
    try:
        toml_sha = _sha256(read_input(d / "model.toml", field="model.toml"))
    except InputFileError as exc:
        raise _refuse(d, f"model.toml {exc.problem}", m) from None
    except OSError:
        raise _refuse(d, "model.toml is missing", m) from None
    if toml_sha != m["source_sha256"]:
        raise _refuse(d, "model.toml was edited after generation (its sha256 is not MANIFEST.json's source_sha256)", m)
    pre = names.c_prefix(m["model"])
    needed = ["model.toml", *(f"{e['symbol']}{ext}" for e in m["functions"] for ext in (".c", ".h", ".casadi")),
              *(f"{pre}{part}{ext}" for part in ("controller", "rollout") for ext in (".c", ".h"))]
    unlisted = [r for r in needed if r not in files]
    if unlisted:
        more = f" (and {len(unlisted) - 1} more)" if len(unlisted) > 1 else ""
        raise _refuse(d, f"MANIFEST.json 'files' does not list {unlisted[0]}{more}", m)
    for rel in sorted(files):
        try:
            data = read_input(d / rel, field=rel, limit=TABLE_FILE_LIMIT)  # not a link to /dev/zero
        except FileNotFoundError:
            raise _refuse(d, f"{rel} is missing", m) from None
        except InputFileError as exc:
            raise _refuse(d, f"{rel} {exc.problem}", m) from None
        except OSError as exc:
            raise _refuse(d, f"{rel} cannot be read ({exc.strerror})", m) from None
        if _sha256(data) != files[rel]:
            raise _refuse(d, f"{rel} was edited after generation (its sha256 is not the one MANIFEST.json records)", m)


def _check_model(d: Path, m: dict, spec: ModelSpec) -> None:
    """The MANIFEST describes model.toml's model; each function has its symbol and the contract's shapes."""
    n = spec.n_joints
    if m["model"] != spec.name:
        raise _refuse(d, f"MANIFEST.json model {m['model']!r} is not model.toml's {spec.name!r}", m)
    if m["n_joints"] != n or m["nq"] != 6 + n:
        raise _refuse(d, f"MANIFEST.json nq = {m['nq']}, n_joints = {m['n_joints']}, model.toml's are {6 + n}, {n}", m)
    if m["joints"] != [{"name": j.name, "type": j.type} for j in spec.joints]:
        raise _refuse(d, "MANIFEST.json joints are not model.toml's", m)
    revolute = [6 + i for i, j in enumerate(spec.joints) if j.type == "revolute"]
    if m["trig_index"] != [3, 4, 5, *revolute]:
        raise _refuse(d, f"MANIFEST.json trig_index {m['trig_index']} is not psi, theta, phi and the revolute joints "
                         f"{[3, 4, 5, *revolute]}", m)
    parametric = m["parametric_inertia"]
    if type(parametric) is not bool:
        raise _refuse(d, f"MANIFEST.json parametric_inertia = {parametric!r} is not true or false", m)
    defaults = m.get("inertial_defaults")
    if parametric and not (isinstance(defaults, list) and len(defaults) == inertial_count(n)
                           and all(type(x) in (int, float) for x in defaults)):
        raise _refuse(d, f"MANIFEST.json inertial_defaults is not {inertial_count(n)} numbers", m)
    expected = expected_signatures(n, len(revolute), parametric)
    recorded = [e["name"] for e in m["functions"]]
    if sorted(recorded) != sorted(expected):
        raise _refuse(d, f"MANIFEST.json functions {recorded} are not the contract's {list(expected)}", m)
    for e in m["functions"]:
        fn = e["name"]
        if e["symbol"] != names.symbol(spec.name, fn):
            raise _refuse(d, f"function {fn} has symbol {e['symbol']!r}, not {names.symbol(spec.name, fn)!r}", m)
        for kind in ("inputs", "outputs"):
            rec = [[a["name"], a["shape"]] for a in e[kind]]
            exp = expected[fn][kind]
            if rec != exp:
                bad = next((i for i, (r, x) in enumerate(zip(rec, exp)) if r != x), None)
                what = (f"{kind} {[r[0] for r in rec]}, the contract's are {[x[0] for x in exp]}" if bad is None
                        or rec[bad][0] != exp[bad][0] else
                        f"{kind[:-1]} {rec[bad][0]} has shape {rec[bad][1]}, the model's is {exp[bad][1]}")
                raise _refuse(d, f"function {fn}: {what}", m)


def verified_manifest(directory: str | Path) -> dict:
    """The ``MANIFEST.json`` of a generated model directory, after checking the directory against it.

    The checks, in order: ``MANIFEST.json`` is a JSON object with the keys
    and types the runtime reads; its ``contract_digest`` is
    :func:`amv_codegen.contract.digest.contract_digest` (else the directory
    was generated for another contract and is stale); ``model.toml`` hashes
    to ``source_sha256``; every file the runtime reads is listed in
    ``files``, and every listed file exists with its sha256; model name,
    ``nq``, joints and ``trig_index`` are model.toml's; every function has
    the symbol :func:`amv_codegen.contract.names.symbol` and the input and
    output names and shapes of
    :func:`amv_codegen.contract.signatures.expected_signatures`.

    A directory is checked once per process while its MANIFEST bytes and its
    listed files' sizes, mtimes and ctimes stay the same.

    Parameters
    ----------
    directory : str or Path
        A model directory (``DIR/<name>``, holding ``MANIFEST.json``).

    Returns
    -------
    dict
        The parsed manifest (a new dict on every call).

    Raises
    ------
    GeneratedModelError
        The first check that fails, in one line that names the file or field.
    """
    d = Path(directory)
    try:
        text = read_input(d / "MANIFEST.json", field="MANIFEST.json")
    except InputFileError as exc:
        raise _refuse(d, f"MANIFEST.json {exc.problem}") from None
    except OSError as exc:
        raise _refuse(d, f"cannot read MANIFEST.json ({exc.strerror})") from None
    try:
        m = json.loads(text)
    except ValueError as exc:  # JSONDecodeError and UnicodeDecodeError
        raise _refuse(d, f"MANIFEST.json is not valid JSON ({exc})") from None
    resolved = d.resolve()
    hit = _VERIFIED.get(resolved)
    if hit is not None and hit[1] == text and hit[0] == _files_key(d, m["files"]):
        return m  # the same MANIFEST bytes passed every check, and no listed file changed since
    _check_structure(d, m)
    # stats taken before the checks: a file that changes while they run gets another key and is checked next time
    key = _files_key(d, m["files"])
    current = contract_digest()
    if m["contract_digest"] != current:
        raise _refuse(d, f"generated for another contract (contract_digest {str(m['contract_digest'])[:12]}..., this "
                         f"runtime's {current[:12]}...): the generation is stale", m)
    _check_files(d, m)
    try:
        spec = load_model_spec(d / "model.toml", default_name=m["model"])
    except ModelFileError as exc:
        raise _refuse(d, f"model.toml: field {exc.field!r}: {exc.problem}", m) from None
    _check_model(d, m, spec)
    if key is not None:
        if len(_VERIFIED) >= 64:
            _VERIFIED.clear()
        _VERIFIED[resolved] = (key, text)
    return m


def _vec(x, n: int, name: str) -> np.ndarray:
    if type(x) is np.ndarray and x.shape == (n,):
        return x
    a = np.asarray(x, dtype=float)
    if a.shape != (n,):
        if a.size == n and a.ndim == 2 and 1 in a.shape:
            return a.reshape(n)
        raise ValueError(f"{name} must have shape ({n},), got {a.shape}")
    return a


class _Lazy:
    """Compiles and binds one function on first call, then replaces itself in the table.

    Each generated function is its own shared library, so a model loads
    instantly and only what is used gets compiled (the linearization of a
    7-joint arm is large).
    """

    def __init__(self, table: dict, directory: Path, entry: dict, tag: str, use_c: bool):
        self._table, self._dir, self._entry, self._tag, self._use_c = table, directory, entry, tag, use_c

    def bind(self):
        verified_manifest(self._dir)  # the files may have changed since load_model: never compile unchecked C
        e = self._entry
        in_sizes = [int(i["shape"][0]) for i in e["inputs"]]
        out_shapes = [tuple(o["shape"]) for o in e["outputs"]]
        if self._use_c:
            lib = ctypes.CDLL(str(compile_library([self._dir / f"{e['symbol']}.c"], tag=self._tag)))
            impl = bind_c_function(lib, e["symbol"], in_sizes, out_shapes)
        else:
            impl = CasadiFunction(self._dir / f"{e['symbol']}.casadi", out_shapes)
        self._table[e["name"]] = impl
        return impl

    def __call__(self, *args):
        return self.bind()(*args)


class Model:
    """A compiled AMV model (eq. 1-9); all arrays float64, SI units, frames of CONVENTIONS.md.

    Use :func:`load_model` to create one.
    """

    def __init__(self, directory: Path, manifest: dict, spec: ModelSpec, fns: dict, payload: np.ndarray, inertial):
        self.directory = directory
        self.manifest = manifest
        self.spec = spec
        self._f = fns
        self.payload = payload
        self.inertial = inertial
        self.name: str = manifest["model"]
        self.nq: int = int(manifest["nq"])
        self.n_joints: int = int(manifest["n_joints"])
        self.gravity_accel: float = float(spec.gravity)
        self._p = (self.payload,) if inertial is None else (self.payload, self.inertial)
        # chi indices of the angles whose [sin, cos] the closed-loop kernels take as ``sc``
        self.trig_index = np.array(manifest.get("trig_index", []), dtype=int)

    # ------------------------------------------------------------- parameters
    @property
    def actuator(self):
        """The model's :class:`~amv_codegen.contract.actuators.Actuator` (its ``[actuator]`` section)."""
        act = self.__dict__.get("_actuator")
        if act is None:
            act = self.__dict__["_actuator"] = actuator_for(self.spec)
        return act

    @property
    def rotors(self):
        """The model's :class:`~amv_codegen.contract.actuators.RotorSet` (its ``[[rotor]]`` tables), or None."""
        if "_rotors" not in self.__dict__:
            self.__dict__["_rotors"] = rotors_for(self.spec)
        return self.__dict__["_rotors"]

    @property
    def rotor_count(self) -> int:
        """Number of rotors, nr (0 when the model has no ``[[rotor]]`` tables)."""
        return 0 if self.rotors is None else self.rotors.count

    def rotor_wrench_matrix(self) -> np.ndarray:
        """``W``, shape (6, nr): body force (N) and moment about B's origin (N m) per newton of each rotor.

        Column i is ``[a_i; p_i x a_i + s_i kappa_i a_i]`` (:func:`amv_codegen.spec.model.rotor_wrench_matrix`);
        shape (6, 0) without rotors.
        """
        return np.zeros((6, 0)) if self.rotors is None else self.rotors.wrench_matrix.copy()

    @property
    def total_mass(self) -> float:
        """Base + links + payload, kg."""
        if self.inertial is None:
            base = self.spec.total_mass
        else:
            base = self.inertial[0] + sum(self.inertial[7 + 10 * i] for i in range(self.n_joints))
        return float(base + self.payload[0])

    @property
    def parametric_inertia(self) -> bool:
        return self.inertial is not None

    @property
    def freeflyer(self):
        """The same vehicle in free-flyer coordinates (Pinocchio's ``JointModelFreeFlyer``), a
        :class:`~amv_codegen.runtime.freeflyer.FreeFlyerView` with this model's payload and inertial parameters.

        ``q = [x, y, z, qx, qy, qz, qw, q_1..q_n]`` (nq = 7 + n), ``v = [v^B; omega^B; dq]``
        (nv = 6 + n); docs/conventions.md, "The free flyer".
        """
        view = self.__dict__.get("_freeflyer")
        if view is None:
            view = self.__dict__["_freeflyer"] = FreeFlyerView(self)
        return view

    def with_payload(self, mass: float, com=(0.0, 0.0, 0.0)) -> "Model":
        """A model carrying a point-mass payload (kg) at ``com`` (m, end-effector frame); shares the library."""
        if not np.isfinite(mass) or mass < 0:
            raise ValueError(f"payload mass must be finite and >= 0, got {mass}")
        p = np.concatenate([[float(mass)], _vec(com, 3, "payload com")])
        return Model(self.directory, self.manifest, self.spec, self._f, p, self.inertial)

    def with_inertial(self, params) -> "Model":
        """Replace the inertial parameters of a model derived with ``--parametric-inertia``."""
        if self.inertial is None:
            raise ValueError(f"{self.name} was derived with baked inertial parameters; re-derive with --parametric-inertia")
        return Model(self.directory, self.manifest, self.spec, self._f, self.payload, _vec(params, self.inertial.size, "inertial"))

    # --------------------------------------------------------------- kinematics
    def ee_pose(self, chi):
        """End-effector pose, eq. (1)-(2).

        Parameters
        ----------
        chi : array_like, shape (nq,)

        Returns
        -------
        p_e : ndarray, shape (3,)
            m, world frame.
        R_e : ndarray, shape (3, 3)
            End-effector frame to world.
        """
        p, R = self._f["ee_pose"](_vec(chi, self.nq, "chi"))
        return p, R

    def jacobians(self, chi):
        """Eq. (3): ``(J_gamma (6, 4 + n), J_sigma (6, 2))``, ``v_e = [dp_e; omega_e]`` in the world frame."""
        Jg, Js, _, _ = self._f["jacobians"](_vec(chi, self.nq, "chi"))
        return Jg, Js

    def clik_kinematics(self, chi):
        """``(p_e (3,), R_e (3, 3), J_gamma (6, 4 + n), J_sigma (6, 2))`` at one point (eq. 1-5), one kernel call."""
        chi = _vec(chi, self.nq, "chi")
        return tuple(self._f["clik_kinematics"](chi, self.angles_sc(chi)))

    def angles_sc(self, chi) -> np.ndarray:
        """``sc``: ``[sin, cos]`` of each angle of ``chi`` the closed-loop kernels take, shape (2 m,).

        The angles are psi, theta, phi and the revolute joints (chi indices
        ``trig_index``); the kernels use these values instead of calling sin/cos.
        """
        a = _vec(chi, self.nq, "chi")[self.trig_index]
        return np.column_stack([np.sin(a), np.cos(a)]).ravel()

    def base_jacobians(self, chi):
        """Eq. (4): ``(J_b (6, 6), J_eb (6, n))``."""
        _, _, Jb, Jeb = self._f["jacobians"](_vec(chi, self.nq, "chi"))
        return Jb, Jeb

    # ----------------------------------------------------------------- dynamics
    def mass_matrix(self, chi) -> np.ndarray:
        """``A(chi)`` of eq. (8), shape (nq, nq), symmetric positive definite."""
        f = self._f["mass_matrix"]
        fast = getattr(f, "fast", None)
        if fast is not None:
            out = fast(chi, *self._p)
            if out is not None:
                return out
        return f(_vec(chi, self.nq, "chi"), *self._p)[0]

    def mass_matrix_rate(self, chi, dchi) -> np.ndarray:
        """``dA/dt`` along ``dchi``, shape (nq, nq)."""
        return self._f["mass_matrix_rate"](_vec(chi, self.nq, "chi"), _vec(dchi, self.nq, "dchi"), *self._p)[0]

    def coriolis_matrix(self, chi, dchi) -> np.ndarray:
        """``B(chi, dchi)`` of eq. (8), Christoffel form, shape (nq, nq)."""
        return self._f["coriolis_matrix"](_vec(chi, self.nq, "chi"), _vec(dchi, self.nq, "dchi"), *self._p)[0]

    def gravity(self, chi) -> np.ndarray:
        """``g(chi)`` of eq. (8), shape (nq,)."""
        return self._f["gravity"](_vec(chi, self.nq, "chi"), *self._p)[0]

    def bias(self, chi, dchi) -> np.ndarray:
        """``B(chi, dchi) dchi + g(chi)``, shape (nq,)."""
        f = self._f["bias"]
        fast = getattr(f, "fast", None)
        if fast is not None:
            out = fast(chi, dchi, *self._p)
            if out is not None:
                return out
        return f(_vec(chi, self.nq, "chi"), _vec(dchi, self.nq, "dchi"), *self._p)[0]

    def forward_dynamics(self, chi, dchi, u) -> np.ndarray:
        """``ddchi`` solving eq. (8) for generalized force ``u`` (nq,); shape (nq,).

        float64 arrays of shape (nq,) go straight to the C function (no copy,
        ~1 us per call); anything else is converted first (ValueError on a
        wrong shape).
        """
        f = self._f["forward_dynamics"]
        fast = getattr(f, "fast", None)
        if fast is not None:
            out = fast(chi, dchi, u, *self._p)
            if out is not None:
                return out
        return f(_vec(chi, self.nq, "chi"), _vec(dchi, self.nq, "dchi"), _vec(u, self.nq, "u"), *self._p)[0]

    def fd_commands(self, chi, dchi, c) -> np.ndarray:
        """``ddchi`` under the actuator commands ``c`` (the closed loop's plant), shape (nq,).

        Equals ``forward_dynamics(chi, dchi, input_matrix(chi) @ c)`` (eq. 8-9),
        with eq. (9) applied in body coordinates inside the kernel.

        Parameters
        ----------
        chi, dchi : array_like, shape (nq,)
        c : array_like, shape (4 + n,)
            ``[thrust (N, +z_B); tau_x, tau_y, tau_z (N m, in B); tau_1..n]``.
        """
        chi = _vec(chi, self.nq, "chi")
        return self._f["fd_commands"](chi, self.angles_sc(chi), _vec(dchi, self.nq, "dchi"),
                                      _vec(c, 4 + self.n_joints, "c"), *self._p)[0]

    def fd_external(self, chi, dchi, c, w_ext) -> np.ndarray:
        """``ddchi`` under the commands ``c`` and an external base wrench ``w_ext`` at B's origin, shape (nq,).

        Equals ``forward_dynamics(chi, dchi, input_matrix(chi) @ c + u_ext)`` with
        ``u_ext = [R_b f_b; T^T R_b m_b; 0]`` (docs/conditions.md).

        Parameters
        ----------
        chi, dchi : array_like, shape (nq,)
        c : array_like, shape (4 + n,)
            Actuator commands, as :meth:`fd_commands`.
        w_ext : array_like, shape (6,)
            ``[f_x, f_y, f_z (N); m_x, m_y, m_z (N m)]`` in the body frame B.
        """
        chi = _vec(chi, self.nq, "chi")
        return self._f["fd_external"](chi, self.angles_sc(chi), _vec(dchi, self.nq, "dchi"),
                                      _vec(c, 4 + self.n_joints, "c"), _vec(w_ext, 6, "w_ext"), *self._p)[0]

    def link_points(self, chi) -> tuple[np.ndarray, np.ndarray]:
        """The arm links' centres of mass in B, shape (3, n) (m), and their point Jacobians w.r.t. ``dq``
        in B axes, shape (3 n, n) (rows ``3 i .. 3 i + 2``: link ``i + 1``), from the ``link_points`` kernel.

        Raises
        ------
        KeyError
            The model has no arm joints, or was derived before the kernel existed.
        """
        chi = _vec(chi, self.nq, "chi")
        c, J = self._f["link_points"](chi, self.angles_sc(chi), *self._p)
        n = self.n_joints
        return np.asarray(c).reshape(3, n), np.asarray(J).reshape(3 * n, n)

    def command_response(self, chi, dchi, c_rest) -> tuple[np.ndarray, np.ndarray]:
        """The forward dynamics as an affine map of ``c_a = [thrust, tau_x, tau_y]``: ``ddchi = R c_a + d``.

        The controller's kdd loop (eq. 13-14 with acceleration feedback) solves
        for those three commands; ``tau_z`` and the joint torques are fixed.

        Parameters
        ----------
        chi, dchi : array_like, shape (nq,)
        c_rest : array_like, shape (1 + n,)
            ``[tau_z (N m, in B); tau_1..n]``.

        Returns
        -------
        R : ndarray, shape (nq, 3)
            ``A^-1 G[:, 0:3]`` (eq. 8-9).
        d : ndarray, shape (nq,)
            ``A^-1 (G[:, 3:] c_rest - B dchi - g)``, the acceleration at ``c_a = 0``.
        """
        chi = _vec(chi, self.nq, "chi")
        R, d = self._f["command_response"](
            chi, self.angles_sc(chi), _vec(dchi, self.nq, "dchi"), _vec(c_rest, 1 + self.n_joints, "c_rest"), *self._p
        )
        return R, d

    def inverse_dynamics(self, chi, dchi, ddchi) -> np.ndarray:
        """``u = A ddchi + B dchi + g``, shape (nq,)."""
        f = self._f["inverse_dynamics"]
        fast = getattr(f, "fast", None)
        if fast is not None:
            out = fast(chi, dchi, ddchi, *self._p)
            if out is not None:
                return out
        return f(
            _vec(chi, self.nq, "chi"), _vec(dchi, self.nq, "dchi"), _vec(ddchi, self.nq, "ddchi"), *self._p
        )[0]

    def fd_derivatives(self, chi, dchi, u):
        """Linearization of the forward dynamics: ``(d ddchi/d chi, d ddchi/d dchi, d ddchi/d u)``, each (nq, nq)."""
        return tuple(
            self._f["fd_derivatives"](
                _vec(chi, self.nq, "chi"), _vec(dchi, self.nq, "dchi"), _vec(u, self.nq, "u"), *self._p
            )
        )

    def energy(self, chi, dchi) -> tuple[float, float]:
        """``(kinetic, potential)`` energy, J (potential zero at z = 0)."""
        T, V = self._f["energy"](_vec(chi, self.nq, "chi"), _vec(dchi, self.nq, "dchi"), *self._p)
        return float(T[0]), float(V[0])

    def kinetic_energy(self, chi, dchi) -> float:
        return self.energy(chi, dchi)[0]

    def potential_energy(self, chi) -> float:
        return self.energy(chi, np.zeros(self.nq))[1]

    # ------------------------------------------------------------------- inputs
    def input_matrix(self, chi) -> np.ndarray:
        """``G`` with ``u = G [thrust; tau_x; tau_y; tau_z; tau_1..n]`` (eq. 9), shape (nq, 4 + n)."""
        f = self._f["input_matrix"]
        fast = getattr(f, "fast", None)
        if fast is not None:
            out = fast(chi)
            if out is not None:
                return out
        return f(_vec(chi, self.nq, "chi"))[0]

    def generalized_force(self, chi, thrust, body_moment, joint_torque) -> np.ndarray:
        """Eq. (9): ``u = [R_b f_b; T^T R_b nu_b; tau]``.

        Parameters
        ----------
        chi : array_like, shape (nq,)
        thrust : float
            N, along +z_B.
        body_moment : array_like, shape (3,)
            N m, ``[tau_x, tau_y, tau_z]`` in B.
        joint_torque : array_like, shape (n,)
            N m (revolute) or N (prismatic).

        Returns
        -------
        ndarray, shape (nq,)
        """
        t = np.asarray(thrust, dtype=float)
        if t.size != 1:
            raise ValueError(f"thrust must be a scalar, got shape {t.shape}")
        return self._f["generalized_force"](
            _vec(chi, self.nq, "chi"),
            t.reshape(1),
            _vec(body_moment, 3, "body_moment"),
            _vec(joint_torque, self.n_joints, "joint_torque"),
        )[0]

    def rotor_generalized_force(self, chi, rotor_thrust, joint_torque) -> np.ndarray:
        """Eq. (9) for the body wrench ``W f`` of rotor thrusts ``f``, shape (nq,).

        The wrench enters as the ideal wrench does (:meth:`generalized_force`): the body force
        ``F = W[:3] f`` as ``R_b F`` on the position rows, the body moment ``W[3:] f`` through the
        moment columns of ``G(chi)`` on the Euler-angle rows, the joint torques unchanged.  With
        vertical rotors ``F = [0, 0, T]``, and this is ``generalized_force(chi, T, W[3:] f, tau)``.

        Parameters
        ----------
        chi : array_like, shape (nq,)
        rotor_thrust : array_like, shape (nr,)
            N, along each rotor's axis.
        joint_torque : array_like, shape (n,)
        """
        from amv_codegen.laws.rotations import euler_zyx_to_matrix

        if self.rotors is None:
            raise ValueError(f"model {self.name!r} has no [[rotor]] tables")
        chi = _vec(chi, self.nq, "chi")
        w = self.rotors.wrench_matrix @ _vec(rotor_thrust, self.rotor_count, "rotor_thrust")
        G = self.input_matrix(chi)
        u = G[:, 1:4] @ w[3:] + np.concatenate((np.zeros(6), _vec(joint_torque, self.n_joints, "joint_torque")))
        u[:3] += euler_zyx_to_matrix(chi[3:6]) @ w[:3]
        return u

    def __repr__(self) -> str:
        return f"Model({self.name!r}, nq={self.nq}, directory={str(self.directory)!r})"


def load_model(path: str | Path | None = None, *, backend: str = "auto") -> Model:
    """Load a generated model.

    Parameters
    ----------
    path : str or Path, optional
        A directory written by ``make derive`` (``DIR/<name>`` or ``DIR`` holding one model), or
        the name of a bundled model (``"borinot"``, ``"pelican_2dof_quadx"``: a name without a path
        separator that is not an existing directory names ``amv_codegen/generated/<name>/``, see
        :func:`bundled_models`); default the bundled benchmark ``generated/pelican_2dof``.
    backend : {"auto", "c", "casadi"}
        ``"c"`` compiles the C sources (cached) and binds them with ctypes;
        ``"casadi"`` loads the serialized functions; ``"auto"`` prefers C and
        falls back to CasADi, warning once, when no compiler is found.

    Raises
    ------
    GeneratedModelError
        The directory fails a check of :func:`verified_manifest` (tampered,
        incomplete or stale); nothing is compiled or bound.
    """
    if backend not in ("auto", "c", "casadi"):
        raise ValueError(f"backend must be one of 'auto', 'c', 'casadi', got {backend!r}")
    d = _resolve(path)
    manifest = verified_manifest(d)
    spec = load_model_spec(d / "model.toml", default_name=manifest["model"])
    use_c = backend in ("auto", "c")
    if use_c and find_compiler() is None:
        if backend == "c":
            raise RuntimeError("backend='c' but no C compiler was found (set CC or install gcc)")
        warn_no_compiler()
        use_c = False
    fns: dict = {}
    for entry in manifest["functions"]:
        fns[entry["name"]] = _Lazy(fns, d, entry, manifest["model"], use_c)
    inertial = None
    if manifest.get("parametric_inertia"):
        inertial = np.array(manifest["inertial_defaults"], dtype=float)
    return Model(d, manifest, spec, fns, np.zeros(4), inertial)
