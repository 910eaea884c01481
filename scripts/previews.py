# Renders PNG previews of a pipeline's outputs with ParaView, and a ParaView state file that
# opens the main ones side by side.
#
#   xvfb-run -a pvpython scripts/previews.py MANIFEST.json DATA_DIR OUT_DIR
#
# MANIFEST.json (testdata/previews.json for the demo) lists {"file": path under DATA_DIR,
# "kind": "points" | "contour" | "surface" | "field", "color": point array (points),
# "array": the array to contour (contour) or colour by its magnitude (field), "time": seconds (default: the last step),
# "title": caption}. Writes OUT_DIR/NN_<file>.png per entry and OUT_DIR/demo.pvsm; exits 1 when
# a file is missing or a picture comes out blank.
import json
import os
import sys

from pvutil import drawn_pixels
from paraview.simple import (AssignViewToLayout, ColorBy, Contour, CreateLayout, CreateView,
                             Delete, OpenDataFile, Outline, SaveScreenshot, SaveState,
                             SetActiveView, Show, Text)

manifest_path, data_dir, out_dir = sys.argv[1:4]
with open(manifest_path) as f:
    manifest = json.load(f)
os.makedirs(out_dir, exist_ok=True)


def show(entry, view):
    path = os.path.join(data_dir, entry["file"])
    src = OpenDataFile(path)
    if src is None:
        raise RuntimeError(f"{entry['file']}: ParaView cannot open it")
    steps = list(getattr(src, "TimestepValues", None) or [])
    if steps:
        t = entry.get("time", steps[-1])
        view.ViewTime = min(steps, key=lambda s: abs(s - t))
    kind = entry.get("kind", "points")
    if kind == "surface":
        d = Show(src, view)
        d.SetRepresentationType("Surface With Edges")
    elif kind == "contour":
        Show(Contour(Input=src, ContourBy=["POINTS", entry["array"]], Isosurfaces=[0.0]), view)
        Show(Outline(Input=src), view)
    elif kind == "field":
        d = Show(src, view)
        d.SetRepresentationType("Surface")
        ColorBy(d, ("POINTS", entry["array"], "Magnitude"))
        d.RescaleTransferFunctionToDataRange(True, False)
        d.SetScalarBarVisibility(view, True)
    else:
        d = Show(src, view)
        d.SetRepresentationType("Points")
        d.PointSize = 3
        if entry.get("color"):
            ColorBy(d, ("POINTS", entry["color"]))
            d.RescaleTransferFunctionToDataRange(True, False)
    return src


failures = []
for k, entry in enumerate(manifest):
    view = CreateView("RenderView")
    view.ViewSize = [800, 500]
    view.OrientationAxesVisibility = 1
    SetActiveView(view)
    try:
        show(entry, view)
    except RuntimeError as e:
        failures.append(str(e))
        Delete(view)
        continue
    caption = Text(Text=entry.get("title", entry["file"]))
    c = Show(caption, view)
    c.FontSize = 14
    c.WindowLocation = "Upper Center"
    view.ResetCamera()
    if not entry.get("flat"):
        cam = view.GetActiveCamera()
        cam.Azimuth(30)
        cam.Elevation(25)
        view.ResetCamera()
    png = os.path.join(out_dir, f"{k:02d}_" + entry["file"].replace("/", "_") + ".png")
    SaveScreenshot(png, view, ImageResolution=[800, 500])
    Delete(view)
    if drawn_pixels(png) < 200:
        failures.append(f"{entry['file']}: blank preview")
    print(f"preview {png}")

# the state file: the first four 3D entries' kinds in a 2 x 2 layout
layout = CreateLayout("demo")
main = [e for e in manifest if e["file"].startswith(("dam3d", "up3d", "patches3d"))][:4]
cells = [1, 2, 5, 6]  # the leaves of a 2 x 2 split
layout.SplitHorizontal(0, 0.5)
layout.SplitVertical(1, 0.5)
layout.SplitVertical(2, 0.5)
for cell, entry in zip([3, 4, 5, 6], main):
    view = CreateView("RenderView")
    show(entry, view)
    view.ResetCamera()
    AssignViewToLayout(view=view, layout=layout, hint=cell)
SaveState(os.path.join(out_dir, "demo.pvsm"))
print(f"state {os.path.join(out_dir, 'demo.pvsm')}")
for f in failures:
    print("FAILED " + f)
sys.exit(1 if failures else 0)
