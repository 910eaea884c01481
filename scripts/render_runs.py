# Renders sph-sim runs side by side at one time: the particles coloured by speed and, where the
# run was written with --vtk, its geometry.vtp (the tank's outline, obstacles in grey, inlets in
# green, sinks in red, as the paper's app marks in- and outflow).
#
#   xvfb-run -a pvpython scripts/render_runs.py OUT.png TIME RUN_DIR [RUN_DIR ...] [--titles "A;B;C"]
#
# RUN_DIR holds frames.pvd (sph-sim --vtk). One 600 x 450 panel per run, joined left to right;
# exits 1 when a run is missing its frames or a panel comes out blank.
import os
import sys
import tempfile

from pvutil import drawn_pixels, white_view
from paraview.simple import (ColorBy, Delete, GetColorTransferFunction, OpenDataFile,
                             Outline, SaveScreenshot, Show, Text, Threshold)

args = sys.argv[1:]
titles = None
if "--titles" in args:
    k = args.index("--titles")
    titles = args[k + 1].split(";")
    del args[k:k + 2]
if len(args) < 3:
    sys.exit('usage: render_runs.py OUT.png TIME RUN_DIR [RUN_DIR ...] [--titles "A;B;C"]')
out, t, runs = args[0], float(args[1]), args[2:]
KIND_COLOURS = {1: [0.6, 0.6, 0.6], 2: [0.1, 0.8, 0.2], 3: [0.9, 0.2, 0.2]}


def geo_bounds(path):
    from vtkmodules.vtkIOXML import vtkXMLPolyDataReader

    r = vtkXMLPolyDataReader()
    r.SetFileName(path)
    r.Update()
    b = r.GetOutput().GetBounds()
    return [b[0], b[2], b[4]], [b[1], b[3], b[5]]


def panel(run, title, png):
    pvd = os.path.join(run, "frames.pvd")
    if not os.path.isfile(pvd):
        sys.exit(f"render_runs: {run}: no frames.pvd (run sph-sim with --vtk)")
    view = white_view(600, 450)
    frames = OpenDataFile(pvd)
    steps = list(frames.TimestepValues or [0.0])
    view.ViewTime = min(steps, key=lambda s: abs(s - t))
    d = Show(frames, view)
    d.SetRepresentationType("Points")
    d.PointSize = 7
    d.RenderPointsAsSpheres = 1
    ColorBy(d, ("POINTS", "velocity", "Magnitude"))
    lut = GetColorTransferFunction("velocity")
    lut.ApplyPreset("Rainbow Uniform", True)
    lut.RescaleTransferFunction(0.0, 2.5)
    geo_path = os.path.join(run, "geometry.vtp")
    if os.path.isfile(geo_path):
        geo = OpenDataFile(geo_path)
        Show(Outline(Input=geo), view).AmbientColor = [0, 0, 0]
        for kind, rgb in KIND_COLOURS.items():
            th = Threshold(Input=geo, Scalars=["CELLS", "kind"])
            try:
                th.LowerThreshold, th.UpperThreshold = kind - 0.5, kind + 0.5
            except AttributeError:
                th.ThresholdRange = [kind - 0.5, kind + 0.5]
            g = Show(th, view)
            ColorBy(g, None)
            g.DiffuseColor = rgb
            g.Opacity = 0.35 if kind == 1 else 0.8
    caption = Show(Text(Text=f"{title}   t = {view.ViewTime:.2f} s"), view)
    caption.FontSize = 13
    caption.Color = [0, 0, 0]
    caption.WindowLocation = "Upper Center"
    # from above the inlet's corner, looking down the lanes
    lo, hi = geo_bounds(geo_path) if os.path.isfile(geo_path) else ([0, 0, 0], [1, 1, 1])
    c = [(a + b) / 2 for a, b in zip(lo, hi)]
    size = max(b - a for a, b in zip(lo, hi))
    view.CameraFocalPoint = [c[0], c[1], c[2]]
    view.CameraPosition = [c[0] - 1.0 * size, lo[1] + 1.8 * size, c[2] + 1.7 * size]
    view.CameraViewUp = [0, 1, 0]
    view.CameraViewAngle = 30
    SaveScreenshot(png, view, ImageResolution=[600, 450])
    Delete(view)
    if drawn_pixels(png) < 200:
        sys.exit(f"render_runs: {run}: blank panel")


tmp = tempfile.mkdtemp()
pngs = []
for k, run in enumerate(runs):
    png = os.path.join(tmp, f"{k}.png")
    panel(run, titles[k] if titles and k < len(titles) else os.path.basename(run.rstrip("/")), png)
    pngs.append(png)

from vtkmodules.vtkIOImage import vtkPNGReader, vtkPNGWriter
from vtkmodules.vtkFiltersCore import vtkImageAppend

app = vtkImageAppend()
app.SetAppendAxis(0)
readers = []
for png in pngs:
    r = vtkPNGReader()
    r.SetFileName(png)
    r.Update()
    readers.append(r)
    app.AddInputConnection(r.GetOutputPort())
w = vtkPNGWriter()
w.SetFileName(out)
w.SetInputConnection(app.GetOutputPort())
w.Write()
print(f"render_runs: {out} ({len(runs)} panels)")
