"""HDF5 snapshots of a State: the whole PyTree for restarts, plus cell fields for viewers.

File layout (one file per snapshot, SI units):

  /state/<leaf path>   every array leaf of the State, with its exact dtype and shape, named
                       from ``jax.tree_util.tree_flatten_with_path`` (``state/u/0``,
                       ``state/p``, ``state/stones/body/x``, ...); None leaves are absent.
  /fields/p            pressure P at cell centres [Pa]
  /fields/a, /fields/f solid and liquid fractions [-] (where the State has them)
  /fields/velocity     cell-centred velocity [m/s], each component the mean of the cell's two
                       faces (on a periodic axis the last cell's upper face is face 0)
  /stones/x, /stones/q stone centres (B, 3) [m] and quaternions (w, x, y, z) (B, 4) [-]
                       (where the State has stones)
  root attributes      ``format`` = "stonejax-snapshot", ``format_version``,
                       ``stonejax_version``, ``time`` [s], ``step``, and the caller's ``attrs``
                       (scene text, parameter summary, seed, ...).

The /fields arrays are stored in the order that XDMF and VTK read C-ordered arrays, x
fastest: a cell field is (nz, ny, nx) and the velocity (nz, ny, nx, 3) with components
(u_x, u_y, u_z); ``field[k, j, i]`` is the cell (i, j, k) of the State's (nx, ny, nz)
arrays. They are copies for viewing (``stonejax.io.xdmf``); only /state is read back.

Crash safety: a snapshot is written to a temporary file beside the target and moved onto
it with ``os.replace`` once complete and flushed, so a failure (an exception, an interrupt)
leaves either the old file or the new one, never a half-written one; the temporary is
removed on any exception. A process killed outright may leave a ``.<name>.<id>.tmp`` file
beside the target; the target itself is still intact.

Restart guarantee: ``read_snapshot(write_snapshot(state))`` returns every leaf bitwise, so
a run continued from a snapshot equals the uninterrupted run bitwise on the same device,
dtype and JAX version (tests/test_io.py).
"""
from __future__ import annotations

import contextlib
import os
import pathlib
import uuid

import h5py
import jax
import jax.numpy as jnp
import numpy as np

FORMAT = "stonejax-snapshot"
FORMAT_VERSION = 1
_RESERVED = ("format", "format_version", "stonejax_version", "time", "step")


@contextlib.contextmanager
def atomic_path(path):
    """A temporary path beside ``path`` to write to; on leaving the block without an error
    the temporary is flushed to disk and moved onto ``path`` (atomically), on any exception
    it is removed and ``path`` is left as it was."""
    path = pathlib.Path(path)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:12]}.tmp")
    try:
        yield tmp
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)
        raise


def leaf_name(key_path) -> str:
    """The readable name of a leaf from its key path: ``u/0``, ``stones/body/x``."""
    parts = []
    for k in key_path:
        for attr in ("name", "key", "idx"):
            if hasattr(k, attr):
                part = str(getattr(k, attr))
                break
        else:
            part = str(k)
        if not part or "/" in part or part in (".", ".."):
            raise ValueError(f"leaf {jax.tree_util.keystr(key_path)}: key {part!r} cannot name an HDF5 dataset")
        parts.append(part)
    return "/".join(parts) if parts else "value"


def _leaves(tree):
    """[(name, leaf)] in the flattening order of ``tree``, and its treedef."""
    flat, treedef = jax.tree_util.tree_flatten_with_path(tree)
    return [(leaf_name(p), leaf) for p, leaf in flat], treedef


def _check_attrs(attrs) -> dict:
    """The caller's attributes as values h5py stores and reads back unchanged."""
    out = {}
    for key, value in (attrs or {}).items():
        if not isinstance(key, str) or not key:
            raise ValueError(f"attrs: key {key!r}: must be a non-empty string")
        if key in _RESERVED:
            raise ValueError(f"attrs[{key!r}]: reserved (the snapshot writes it itself); use another name")
        if isinstance(value, (str, bool, int, float, np.generic)):
            out[key] = value
            continue
        arr = np.asarray(value) if isinstance(value, (list, tuple, np.ndarray, jax.Array)) else None
        if arr is None or arr.dtype.kind not in "biuf":
            raise ValueError(f"attrs[{key!r}] = {value!r}: must be a string, a number or an array of numbers")
        out[key] = arr.item() if arr.ndim == 0 else arr
    return out


def _version() -> str:
    import stonejax
    version = getattr(stonejax, "__version__", None)
    if version is None:
        import importlib.metadata
        version = importlib.metadata.version("stonejax")
    return str(version)


def _storable(a: np.ndarray) -> np.ndarray:
    """``a``, or its bits as unsigned integers for dtypes HDF5 lacks (bfloat16, ...)."""
    return a.view(f"u{a.dtype.itemsize}") if a.dtype.kind == "V" else a


def cell_velocity(u, shape) -> np.ndarray:
    """Velocity at the cell centres, (nx, ny, nz, 3) [m/s], from the stored face arrays
    ``u``: component c is the mean of the two faces normal to axis c. The axis is periodic
    where the face array has n entries along it (the upper face of the last cell is face 0),
    bounded where it has n + 1."""
    comps = []
    for c in range(3):
        a = np.asarray(u[c])
        n = shape[c]
        if a.shape[c] == n:
            hi = np.roll(a, -1, axis=c)
        elif a.shape[c] == n + 1:
            a, hi = np.take(a, np.arange(n), axis=c), np.take(a, np.arange(1, n + 1), axis=c)
        else:
            raise ValueError(f"u[{c}].shape = {a.shape}: must have {n} (periodic) or {n + 1} faces along "
                             f"axis {c} for cells of shape {tuple(shape)}")
        comps.append(0.5 * (a + hi))
    return np.stack(comps, axis=-1)


def _zyx(a: np.ndarray) -> np.ndarray:
    """A cell array (nx, ny, nz, ...) in viewer order (nz, ny, nx, ...)."""
    return np.ascontiguousarray(np.swapaxes(a, 0, 2))


def _write_fields(f, state):
    p = np.asarray(state.p)
    g = f.create_group("fields")
    g.create_dataset("p", data=_zyx(p))
    for name in ("a", "f"):
        value = getattr(state, name, None)
        if value is not None:
            g.create_dataset(name, data=_zyx(np.asarray(value)))
    g.create_dataset("velocity", data=_zyx(cell_velocity(state.u, p.shape)))
    body = getattr(getattr(state, "stones", None), "body", None)
    if body is not None:
        s = f.create_group("stones")
        s.create_dataset("x", data=np.asarray(body.x))
        s.create_dataset("q", data=np.asarray(body.q))


def write_snapshot(path, state, *, attrs=None):
    """Write ``state`` (a ``stonejax.State``) to the HDF5 file ``path`` (layout in the module
    docstring), crash-safe: an existing file at ``path`` is replaced only by a complete one.

    ``attrs``: root attributes to add (strings, numbers, arrays of numbers), e.g. the scene
    text, a parameter summary, the seed; ``read_snapshot(..., expect=...)`` checks them.
    Returns ``path``."""
    extra = _check_attrs(attrs)
    leaves, _ = _leaves(state)
    arrays = [(name, np.asarray(leaf)) for name, leaf in leaves if leaf is not None]
    with atomic_path(path) as tmp, h5py.File(tmp, "x") as f:
        f.attrs["format"] = FORMAT
        f.attrs["format_version"] = FORMAT_VERSION
        f.attrs["stonejax_version"] = _version()
        f.attrs["time"] = float(state.t)
        f.attrs["step"] = int(state.step)
        for key, value in extra.items():
            f.attrs[key] = value
        g = f.create_group("state")
        for name, a in arrays:
            ds = g.create_dataset(name, data=_storable(a))
            ds.attrs["dtype"] = a.dtype.name
        _write_fields(f, state)
    return path


def _show(value, limit=120):
    text = repr(value.tolist() if isinstance(value, np.ndarray) else value)
    return text if len(text) <= limit else text[:limit] + f"... ({len(text)} characters)"


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.shape(a) == np.shape(b) and bool(np.array_equal(a, b))
    return bool(a == b)


def _check_expect(f, expect, path):
    for key, want in (expect or {}).items():
        if key not in f.attrs:
            raise ValueError(f"snapshot {path}: attribute {key!r} is absent; expected {_show(want)} "
                             f"(snapshot from another scene?)")
        have = f.attrs[key]
        if isinstance(have, bytes):
            have = have.decode()
        if not _same(have, want):
            raise ValueError(f"snapshot {path}: attribute {key!r} is {_show(have)} in the file; expected "
                             f"{_show(want)} (snapshot from another scene?)")


def _spec(leaf):
    dtype = getattr(leaf, "dtype", None)
    return tuple(np.shape(leaf)), np.dtype(dtype if dtype is not None else np.asarray(leaf).dtype)


def read_snapshot(path, like, *, expect=None):
    """The State stored in the snapshot ``path``, with the tree structure of the template
    ``like`` (a State of the same scene, e.g. from the scene's builder, or its
    ``jax.eval_shape``); every leaf is bitwise the one written.

    Checks, before building anything: the file exists (``FileNotFoundError``) and is a
    stonejax snapshot; its /state holds exactly the template's leaves, each with the
    template's shape and dtype; each ``expect`` item (name -> value) equals the root
    attribute of that name. A failed check raises ``ValueError`` naming the leaf or the
    attribute with the file's and the expected values."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"read_snapshot: {path}: no such file")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise ValueError(f"read_snapshot: {path}: not an HDF5 file ({e})") from None
    with f:
        if f.attrs.get("format") != FORMAT or not isinstance(f.get("state"), h5py.Group):
            raise ValueError(f"read_snapshot: {path}: not a stonejax snapshot (no format = {FORMAT!r} "
                             f"attribute and /state group)")
        version = int(f.attrs.get("format_version", -1))
        if version != FORMAT_VERSION:
            raise ValueError(f"read_snapshot: {path}: format_version {version}; this stonejax reads "
                             f"{FORMAT_VERSION}")
        _check_expect(f, expect, path)
        leaves, treedef = _leaves(like)
        names = [name for name, _ in leaves]
        stored = []
        f["state"].visititems(lambda name, obj: stored.append(name) if isinstance(obj, h5py.Dataset) else None)
        missing = [n for n in names if n not in set(stored)]
        extra = sorted(set(stored) - set(names))
        if missing:
            shown = ", ".join(f"state/{n}" for n in missing[:8]) + (", ..." if len(missing) > 8 else "")
            raise ValueError(f"read_snapshot: {path}: leaf state/{missing[0]} of the template is absent from "
                             f"the file ({len(missing)} absent: {shown}); snapshot from another scene?")
        if extra:
            shown = ", ".join(f"state/{n}" for n in extra[:8]) + (", ..." if len(extra) > 8 else "")
            raise ValueError(f"read_snapshot: {path}: the file has {len(extra)} leaves the template lacks "
                             f"({shown}); snapshot from another scene?")
        arrays = []
        for name, leaf in leaves:
            ds = f["state"][name]
            dtype = np.dtype(ds.attrs["dtype"]) if "dtype" in ds.attrs else ds.dtype
            shape, want = _spec(leaf)
            if ds.shape != shape or dtype != want:
                raise ValueError(f"read_snapshot: {path}: leaf state/{name} is {ds.shape} {dtype.name} in the "
                                 f"file; the template expects {shape} {want.name}")
            arrays.append(np.asarray(ds[()]).view(dtype).reshape(shape))
    out = []
    for (name, leaf), a in zip(leaves, arrays):
        if isinstance(leaf, np.ndarray):
            out.append(a)
            continue
        sharding = getattr(leaf, "sharding", None)
        # onto the template's devices where it is sharded over several; on one device left
        # uncommitted as a fresh state is, so that the run's compiled programs serve it
        spread = sharding is not None and len(getattr(sharding, "device_set", ())) > 1
        x = jax.device_put(a, sharding) if spread else jnp.asarray(a)
        if x.dtype != a.dtype:
            raise ValueError(f"read_snapshot: leaf state/{name} is {a.dtype.name} but JAX made it "
                             f"{x.dtype.name}; enable jax_enable_x64 to read 64-bit snapshots")
        out.append(x)
    return jax.tree_util.tree_unflatten(treedef, out)
