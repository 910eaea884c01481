#!/usr/bin/env python3
"""numpy side of the NPY/NPZ interop test (tests/integration/test_numpy_interop.rs).

  npy_interop.py write DIR   write arrays with numpy for the Rust side to read
  npy_interop.py check DIR   load what the Rust side wrote and check shapes, dtypes, values

Values follow formulas both sides compute independently: flat index k -> 0.5 * k (floats),
-k (integers); 2D position row i -> (i, 2i, 3i) * 0.25.
"""
import sys
import numpy as np


def ramp(shape, dtype):
    n = int(np.prod(shape))
    k = np.arange(n)
    v = 0.5 * k if np.dtype(dtype).kind == "f" else -k
    return v.astype(dtype).reshape(shape)


def write(d):
    np.save(f"{d}/c_f32.npy", ramp((4, 3), np.float32))
    fa = np.asfortranarray(np.array([[10 * i + j for j in range(5)] for i in range(3)], dtype=np.float64))
    assert not fa.flags.c_contiguous
    np.save(f"{d}/fortran_f64.npy", fa)
    np.save(f"{d}/big_f32.npy", ramp((6, 2), np.float32).astype(">f4"))
    np.save(f"{d}/big_i64.npy", ramp((7,), np.int64).astype(">i8"))
    np.save(f"{d}/u8.npy", np.arange(4, dtype=np.uint8))
    pos = (np.arange(5)[:, None] * np.array([1, 2, 3])[None, :] * 0.25).astype(np.float32)
    frame = dict(pos=pos, vel=ramp((5, 3), np.float32), rho=ramp((5,), np.float32), id=ramp((5,), np.int64))
    np.savez(f"{d}/frame.npz", **frame)
    np.savez_compressed(f"{d}/frame_compressed.npz", **frame)
    np.savez(f"{d}/grid4.npz", values=ramp((3, 4, 5, 6), np.float32),
             origin=np.array([0.0, 1.0, 2.0, 3.0]), spacing=np.array([0.1, 0.2, 0.3, 0.4]))


def check(d):
    def expect(arr, shape, dtype, want):
        assert arr.shape == shape, (arr.shape, shape)
        assert arr.dtype == np.dtype(dtype), (arr.dtype, dtype)
        assert arr.dtype.byteorder in ("<", "=", "|"), arr.dtype.byteorder
        np.testing.assert_array_equal(arr, want)

    f = np.load(f"{d}/rust_frame3.npz")
    assert sorted(f.files) == ["id", "p", "pos", "rho", "source", "vel"], f.files
    n = 7
    pos = (np.arange(n)[:, None] * np.array([1, 2, 3])[None, :] * 0.25).astype(np.float32)
    expect(f["pos"], (n, 3), np.float32, pos)
    expect(f["vel"], (n, 3), np.float32, ramp((n, 3), np.float32))
    expect(f["rho"], (n,), np.float32, ramp((n,), np.float32))
    expect(f["p"], (n,), np.float32, ramp((n,), np.float32))
    expect(f["id"], (n,), np.int64, ramp((n,), np.int64))
    expect(f["source"], (n,), np.int64, ramp((n,), np.int64))
    f2 = np.load(f"{d}/rust_frame2.npz")
    expect(f2["pos"], (n, 2), np.float32, pos[:, :2])
    g = np.load(f"{d}/rust_grid3v.npz")
    expect(g["values"], (4, 5, 6, 3), np.float32, ramp((4, 5, 6, 3), np.float32))
    expect(g["origin"], (3,), np.float64, np.array([0.5, -1.0, 2.0]))
    expect(g["spacing"], (3,), np.float64, np.array([0.1, 0.2, 0.3]))
    expect(g["alpha"], (2,), np.float64, np.array([0.25, 0.75]))
    expect(np.load(f"{d}/rust_i32.npy"), (3, 4), np.int32, ramp((3, 4), np.int32))
    expect(np.load(f"{d}/rust_f64.npy"), (2, 3, 4), np.float64, ramp((2, 3, 4), np.float64))
    print("numpy interop: all checks passed")


if __name__ == "__main__":
    {"write": write, "check": check}[sys.argv[1]](sys.argv[2])
