# Check with ParaView itself that our VTK outputs open and hold what they should.
#
#   pvpython scripts/pv_verify.py MANIFEST.json [--png DIR]
#
# MANIFEST.json is a list of {"file": path, "points": N (or a list, one per timestep),
# "timesteps": T (optional),
# "arrays": {name: components}} objects. For every entry ParaView opens the file (a .pvd at
# every timestep), and the point count, the timestep count and each named point array with
# its component count must match; "cells": C also checks the cell count. Prints one line per
# file, then every mismatch, and exits 1 if there was one. With --png DIR (needs an X display,
# e.g. under xvfb-run) it also renders a preview per file, DIR/<file with / as _>.png: points,
# or with "contour": NAME the zero contour of that array and the outline, or with
# "surface": true the mesh's surface with its edges (series at their last timestep); a preview
# with fewer than 20 pixels off the background is a mismatch.
import json
import os
import sys

from pvutil import drawn_pixels
from paraview.simple import OpenDataFile, UpdatePipeline

args = sys.argv[1:]
png_dir = None
if "--png" in args:
    i = args.index("--png")
    png_dir = args[i + 1]
    del args[i:i + 2]
manifest_path = args[0]
with open(manifest_path) as f:
    manifest = json.load(f)
base = os.path.dirname(os.path.abspath(manifest_path))

failures = []
for entry in manifest:
    path = os.path.join(base, entry["file"])
    src = OpenDataFile(path)
    if src is None:
        failures.append(f"{entry['file']}: ParaView cannot open it")
        continue
    steps = list(getattr(src, "TimestepValues", None) or [])
    if "timesteps" in entry and len(steps) != entry["timesteps"]:
        failures.append(f"{entry['file']}: {len(steps)} timesteps, expected {entry['timesteps']}")
    for k, t in enumerate(steps or [0.0]):
        UpdatePipeline(time=t, proxy=src)
        info = src.GetDataInformation()
        n = info.GetNumberOfPoints()
        want = entry["points"][k] if isinstance(entry["points"], list) else entry["points"]
        if n != want:
            failures.append(f"{entry['file']} at t={t}: {n} points, expected {want}")
        if entry.get("cells") is not None and info.GetNumberOfCells() != entry["cells"]:
            failures.append(f"{entry['file']} at t={t}: {info.GetNumberOfCells()} cells, expected {entry['cells']}")
        arrays = {name: src.PointData[name].GetNumberOfComponents() for name in src.PointData.keys()}
        for name, comps in entry.get("arrays", {}).items():
            if name not in arrays:
                failures.append(f"{entry['file']} at t={t}: no point array '{name}' (has {sorted(arrays)})")
            elif arrays[name] != comps:
                failures.append(f"{entry['file']} at t={t}: '{name}' has {arrays[name]} components, expected {comps}")
    print(f"FILE {entry['file']} points={n} timesteps={len(steps)} arrays={arrays}")
    if png_dir:
        from paraview.simple import CreateView, Contour, Delete, SaveScreenshot, SetActiveView, Show, Outline
        os.makedirs(png_dir, exist_ok=True)
        view = CreateView("RenderView")
        view.ViewSize = [640, 480]
        view.OrientationAxesVisibility = 0
        SetActiveView(view)
        scalar = entry.get("contour")
        if entry.get("surface"):
            d = Show(src, view)
            d.SetRepresentationType("Surface With Edges")
        elif scalar:
            Show(Contour(Input=src, ContourBy=["POINTS", scalar], Isosurfaces=[0.0]), view)
            Show(Outline(Input=src), view)
        else:
            d = Show(src, view)
            d.SetRepresentationType("Points")
            d.PointSize = 3
        view.ResetCamera()
        png = entry["file"].replace("/", "_").replace("\\", "_") + ".png"
        if steps:
            view.ViewTime = steps[-1]
        SaveScreenshot(os.path.join(png_dir, png), view, ImageResolution=[640, 480])
        Delete(view)
        drawn = drawn_pixels(os.path.join(png_dir, png))
        if drawn < 20:
            failures.append(f"{entry['file']}: blank preview ({drawn} pixels differ from the background)")

for f in failures:
    print("MISMATCH " + f)
sys.exit(1 if failures else 0)
