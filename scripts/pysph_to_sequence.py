#!/usr/bin/env python3
"""A PySPH output directory (or file list) as a liquid-dl sequence directory.

    python3 scripts/pysph_to_sequence.py PYSPH_OUTPUT_DIR -o SEQ [--array fluid] [--fps F]

PySPH dumps every --pfreq iterations, at uneven times (its time step adapts). A sequence's
frames are evenly spaced, so frame k is placed at t = k / F (F: --fps, default one frame per
median dump interval) with positions, velocities, density and pressure interpolated linearly
between the two dumps around it (particles are matched by PySPH's gid where it is unique, as in
parallel runs, else by their order, which serial PySPH keeps). Writes frame_%05d.npz (pos, vel,
rho, p, id) and a meta.json with dim, dt_frame and spacing (--spacing, or the median distance of
a particle to its nearest neighbour in the first dump); the domain is left to the readers (the
particles' bounds).

The dumps are read without running code from them: PySPH's .npz dumps keep their dictionaries
as pickled objects, and unpickling an untrusted file can run any program (a dump holding a
pickled os.system would run it). They are unpickled here by a restricted unpickler that builds
only numpy arrays, dtypes and plain containers and refuses everything else with an error naming
the file; .hdf5/.h5 dumps are read through h5py (datasets and attributes, no pickle). PySPH
itself is not needed; numpy is, and h5py for HDF5 dumps. At most 100,000 frames are written (as
sph-sim), and an existing output directory is refused before anything is read.
"""
import argparse
import io
import json
import os
import pickle
import re
import sys
import zipfile

import numpy as np

MAX_FRAMES = 100_000

# what a PySPH dump's pickles may build: numpy arrays, scalars and dtypes (plain dicts, lists,
# strings and numbers are pickle opcodes, not globals)
SAFE_GLOBALS = {
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy.core.numeric", "_frombuffer"),
    ("numpy._core.numeric", "_frombuffer"),
    ("collections", "OrderedDict"),
}


def fail(msg):
    print(f"pysph_to_sequence: error: {msg}", file=sys.stderr)
    sys.exit(1)


class SafeUnpickler(pickle.Unpickler):
    def find_class(self, module, name):
        if (module, name) in SAFE_GLOBALS:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(
            f"it asks to run {module}.{name}, which a PySPH dump never needs (refused: "
            "unpickling runs code)")


def read_npy(data, path, member):
    """One .npy member of an .npz: plain arrays by numpy, object arrays by SafeUnpickler."""
    f = io.BytesIO(data)
    try:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
        else:
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
    except ValueError as e:
        fail(f"{path}: member {member} is not a numpy array ({e})")
    if not dtype.hasobject:
        f.seek(0)
        return np.lib.format.read_array(f, allow_pickle=False)
    try:
        return SafeUnpickler(f).load()
    except Exception as e:  # noqa: BLE001 -- any failure is the file's
        fail(f"{path}: member {member} cannot be read: {e}")


def as_dict(x, path, what):
    """A PySPH dictionary stored as a 0-d object array."""
    if isinstance(x, np.ndarray) and x.dtype.hasobject and x.shape == ():
        x = x.item()
    if not isinstance(x, dict):
        fail(f"{path}: '{what}' is not a dictionary (not a PySPH dump?)")
    return {k.decode() if isinstance(k, bytes) else k: v for k, v in x.items()}


def load_npz(path, array):
    try:
        z = zipfile.ZipFile(path)
        members = {m[:-4]: z.read(m) for m in z.namelist() if m.endswith(".npy")}
    except (zipfile.BadZipFile, OSError) as e:
        fail(f"{path}: not a readable .npz ({e})")
    data = {k: read_npy(v, path, k) for k, v in members.items()}
    if "solver_data" not in data:
        fail(f"{path}: no 'solver_data' (not a PySPH dump?)")
    solver = as_dict(data["solver_data"], path, "solver_data")
    if "particles" in data:  # version 2: {name: {"arrays": {prop: values}, ...}}
        arrays = {k: as_dict(v, path, k).get("arrays")
                  for k, v in as_dict(data["particles"], path, "particles").items()}
    elif "arrays" in data:  # version 1: {name: {prop: values}}
        arrays = as_dict(data["arrays"], path, "arrays")
    else:
        fail(f"{path}: neither 'particles' nor 'arrays' (not a PySPH dump?)")
    if array not in arrays:
        fail(f"{path}: no particle array '{array}' (has {sorted(arrays)})")
    props = as_dict(arrays[array], path, array)
    return float(np.asarray(solver.get("t", np.nan))), props


def load_hdf5(path, array):
    try:
        import h5py
    except ImportError:
        fail(f"{path}: reading HDF5 dumps needs h5py (pip install h5py)")
    try:
        with h5py.File(path, "r") as f:
            t = float(f["solver_data"].attrs["t"])
            names = sorted(f["particles"].keys())
            if array not in names:
                fail(f"{path}: no particle array '{array}' (has {names})")
            g = f["particles"][array]["arrays"]
            props = {k: g[k][()] for k in g.keys()}
    except (OSError, KeyError) as e:
        fail(f"{path}: not a PySPH HDF5 dump ({e})")
    return t, props


def dump_files(inputs):
    files = []
    for i in inputs:
        if os.path.isdir(i):
            found = [os.path.join(i, n) for n in os.listdir(i)
                     if n.endswith((".npz", ".hdf5", ".h5"))]

            def iteration(p):
                m = re.search(r"(\d+)\.(npz|hdf5|h5)$", p)
                return (int(m.group(1)) if m else -1, p)
            files += sorted(found, key=iteration)
        elif os.path.isfile(i):
            files.append(i)
        else:
            fail(f"{i}: no such file or directory")
    return files


def nearest_spacing(pos):
    """The median nearest-neighbour distance (of at most 2,000 sampled particles)."""
    rng = np.random.default_rng(0)
    sample = pos[rng.choice(len(pos), min(len(pos), 2000), replace=False)]
    best = np.full(len(sample), np.inf)
    for start in range(0, len(pos), 4096):
        d2 = ((sample[:, None, :] - pos[None, start:start + 4096, :]) ** 2).sum(-1)
        d2[d2 == 0] = np.inf
        best = np.minimum(best, d2.min(1))
    return float(np.sqrt(np.median(best)))


def positive(name):
    def parse(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{text}' is not a number")
        if not (np.isfinite(v) and v > 0):
            raise argparse.ArgumentTypeError(f"{name} must be a positive number, not {text}")
        return v
    return parse


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("inputs", nargs="+", help="a PySPH output directory, or its .npz/.hdf5 files")
    ap.add_argument("-o", "--output", required=True, help="the sequence directory to write")
    ap.add_argument("--array", default="fluid", help="the particle array to convert (default fluid)")
    ap.add_argument("--fps", type=positive("--fps"), help="frames per second of the sequence")
    ap.add_argument("--spacing", type=positive("--spacing"),
                    help="the particle spacing (default: from the first dump)")
    a = ap.parse_args()
    if os.path.exists(a.output):
        fail(f"{a.output}: exists (choose a new output directory)")
    files = dump_files(a.inputs)
    if len(files) < 2:
        fail(f"{a.inputs[0]}: fewer than two PySPH output files")
    dumps = []
    for f in files:
        t, pa = (load_hdf5 if f.endswith((".hdf5", ".h5")) else load_npz)(f, a.array)
        missing = [k for k in ("x", "y") if k not in pa]
        if missing:
            fail(f"{f}: particle array '{a.array}' has no {', '.join(missing)}")
        n = len(np.asarray(pa["x"]))
        col = {}
        for k in ("x", "y", "z", "u", "v", "w", "rho", "p"):
            c = np.asarray(pa.get(k, np.zeros(n)), dtype=np.float64).reshape(-1)
            if len(c) != n:
                fail(f"{f}: '{k}' has {len(c)} values for {n} particles")
            if not np.all(np.isfinite(c)):
                i = int(np.argmin(np.isfinite(c)))
                fail(f"{f}: '{k}' of particle {i} is {c[i]} (not a finite number)")
            col[k] = c
        gid = np.asarray(pa.get("gid", np.arange(n)), dtype=np.int64).reshape(-1)
        if len(gid) != n or len(np.unique(gid)) != n:  # serial runs: gid unset, order kept
            gid = np.arange(n, dtype=np.int64)
        if not np.isfinite(t):
            fail(f"{f}: the dump's time is {t}")
        order = np.argsort(gid, kind="stable")
        cols = [col[k][order] for k in ("x", "y", "z", "u", "v", "w", "rho", "p")]
        dumps.append((t, gid[order], cols, f))
    dumps.sort(key=lambda d: d[0])
    times = np.array([d[0] for d in dumps])
    if np.any(np.diff(times) <= 0):
        fail("two PySPH dumps have the same time")
    gid0 = dumps[0][1]
    for t, g, _, f in dumps:
        if len(g) != len(gid0) or np.any(g != gid0):
            fail(f"{f}: the particles of the dump at t = {t} differ from the first dump's "
                 "(added or removed particles)")
    if len(gid0) == 0:
        fail(f"{dumps[0][3]}: particle array '{a.array}' is empty")
    dim = 3 if any(np.any(c[2] != 0) or np.any(c[5] != 0) for _, _, c, _ in dumps) else 2
    spacing = a.spacing or nearest_spacing(np.stack(dumps[0][2][0:dim], 1))
    if not (np.isfinite(spacing) and spacing > 0):
        fail(f"{dumps[0][3]}: no particle spacing can be measured (give --spacing)")
    fps = a.fps or 1.0 / float(np.median(np.diff(times)))
    dt = 1.0 / fps
    span = (times[-1] - times[0]) / dt
    if not (span < MAX_FRAMES):
        fail(f"--fps {fps:g} over the dumps' {times[-1] - times[0]:g} s makes {span:.3g} frames; "
             f"at most {MAX_FRAMES} are written (lower --fps)")
    n_frames = int(np.floor(span + 1e-9)) + 1
    tmp = os.path.join(os.path.dirname(os.path.abspath(a.output)),
                       f".{os.path.basename(os.path.abspath(a.output))}.{os.getpid()}.partial")
    os.makedirs(tmp)
    try:
        for k in range(n_frames):
            t = times[0] + k * dt
            j = min(max(int(np.searchsorted(times, t, side="right")) - 1, 0), len(times) - 2)
            s = (t - times[j]) / (times[j + 1] - times[j])
            c = [(1 - s) * c0 + s * c1 for c0, c1 in zip(dumps[j][2], dumps[j + 1][2])]
            pos = np.stack(c[0:dim], 1).astype(np.float32)
            vel = np.stack(c[3:3 + dim], 1).astype(np.float32)
            np.savez(os.path.join(tmp, f"frame_{k:05d}.npz"), pos=pos, vel=vel,
                     rho=c[6].astype(np.float32), p=c[7].astype(np.float32), id=gid0)
        meta = {"tool": "pysph_to_sequence.py", "dim": dim, "dt_frame": dt, "spacing": spacing,
                "scene": {"pysph_files": files, "array": a.array, "dump_times": times.tolist()}}
        with open(os.path.join(tmp, "meta.json"), "w") as f:
            json.dump(meta, f, indent=1)
        if os.path.exists(a.output):
            fail(f"{a.output}: appeared while converting (choose a new output directory)")
        os.rename(tmp, a.output)
    finally:
        if os.path.exists(tmp):
            import shutil
            shutil.rmtree(tmp, ignore_errors=True)
    print(f"pysph_to_sequence: {n_frames} frames of {len(gid0)} particles ({dim}D, spacing {spacing:.4g}, "
          f"{fps:.4g} fps) -> {a.output}", file=sys.stderr)


if __name__ == "__main__":
    main()
