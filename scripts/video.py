# Renders sequences side by side, frame by frame, with one camera, into an MP4 (ParaView for the
# pictures, ffmpeg for the video):
#
#   xvfb-run -a pvpython scripts/video.py OUT.mp4 [--fps 10] [--color ARRAY] [--box LO,HI]
#       TITLE=SEQ_DIR[@N]|SURFACES.pvd ...
#
# Each SEQ_DIR is a sequence written with --vtk (frame_%05d.vtp): the panel shows its points,
# coloured by ARRAY (default: source, the input point each output point came from; a panel
# without that array is drawn in one colour). A SURFACES.pvd is a series of surfaces (e.g.
# defo-train generate --mesh on a 4D model: OUT_surface.pvd, one mesh per time node): the panel
# shows them shaded. SEQ_DIR@N takes every N-th frame (a run written at N times the others'
# frame rate). Panels are titled TITLE, for the frames every panel has. The camera looks at
# the domain (--box x0,y0,z0,x1,y1,z1, else the first panel's meta.json; drawn as a grey box)
# from the front, a little from above.
# Exits 1 when a panel has no frames or a picture comes out blank.
import glob
import json
import os
import shutil
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET

from pvutil import drawn_pixels, white_view
from paraview.simple import (Box, ColorBy, Delete, GetColorTransferFunction,
                             SaveScreenshot, SetActiveView, Show, Text, XMLPolyDataReader)

args = sys.argv[1:]
out = args.pop(0)
fps, color, box = 10, "source", None
while args and args[0].startswith("--"):
    flag = args.pop(0)
    if flag == "--fps":
        fps = int(args.pop(0))
    elif flag == "--color":
        color = args.pop(0)
    elif flag == "--box":
        box = [float(x) for x in args.pop(0).split(",")]
        if len(box) != 6:
            sys.exit("video.py: --box takes x0,y0,z0,x1,y1,z1")
    else:
        sys.exit(f"video.py: unknown flag {flag}")
# TITLE=PATH split at the last "=" (titles may hold one: "gamma = 0")
panels = [a.rsplit("=", 1) for a in args]
if not panels or any(len(p) != 2 for p in panels):
    sys.exit("video.py: give panels as TITLE=SEQ_DIR or TITLE=SURFACES.pvd")


def series(path):
    """The files of a panel, in time order, and whether they are surfaces."""
    if path.endswith(".pvd"):
        base = os.path.dirname(path)
        sets = ET.parse(path).getroot().iter("DataSet")
        files = [os.path.join(base, e.get("file")) for e in sorted(sets, key=lambda e: float(e.get("timestep", 0)))]
        return files, True
    step = 1
    if "@" in os.path.basename(path):
        path, n = path.rsplit("@", 1)
        step = int(n)
    return sorted(glob.glob(os.path.join(path, "frame_*.vtp")))[::step], False


frames, surface = [], []
for title, d in panels:
    f, surf = series(d)
    if not f:
        sys.exit(f"video.py: {d}: no frame_*.vtp (write the sequence with --vtk) and not a .pvd of surfaces")
    frames.append(f)
    surface.append(surf)
n = min(len(f) for f in frames)
if box is None:
    with open(os.path.join(panels[0][1].rsplit("@", 1)[0], "meta.json")) as f:
        meta = json.load(f)
    box = meta["domain_min"] + [0.0] * (3 - len(meta["domain_min"])) + \
        meta["domain_max"] + [0.0] * (3 - len(meta["domain_max"]))
lo, hi = box[:3], box[3:]
centre = [(a + b) / 2 for a, b in zip(lo, hi)]


def camera_distance(lo, hi, centre, view_angle=24.0, aspect=4 / 3, fill=0.9):
    """The distance along (0, 0.45, 1.9) from the centre at which every corner of the box is
    inside `fill` of the frame (found by bisection: the corners' angles shrink with distance)."""
    import math
    n = math.sqrt(0.45 ** 2 + 1.9 ** 2)
    back = [0.0, 0.45 / n, 1.9 / n]                      # from the centre towards the camera
    up = [0.0, 1.9 / n, -0.45 / n]                       # the view's up, orthogonal to it
    right = [1.0, 0.0, 0.0]
    tv = math.tan(math.radians(view_angle) / 2) * fill
    th = tv * aspect
    corners = [[(hi if m >> a & 1 else lo)[a] for a in range(3)] for m in range(8)]

    def fits(dist):
        for c in corners:
            v = [c[a] - centre[a] for a in range(3)]
            depth = dist - sum(v[a] * back[a] for a in range(3))
            if depth <= 0:
                return False
            if abs(sum(v[a] * right[a] for a in range(3))) > th * depth:
                return False
            if abs(sum(v[a] * up[a] for a in range(3))) > tv * depth:
                return False
        return True

    a, b = 0.0, 1.0
    while not fits(b):
        b *= 2
    for _ in range(40):
        m = 0.5 * (a + b)
        a, b = (a, m) if fits(m) else (m, b)
    return b, back


tmp = tempfile.mkdtemp(prefix="liquid-video-")
W, H = 480, 360
try:
    for p, ((title, d), files) in enumerate(zip(panels, frames)):
        view = white_view(W, H)
        SetActiveView(view)
        reader = XMLPolyDataReader(FileName=files[:n])
        rep = Show(reader, view)
        if surface[p]:
            rep.SetRepresentationType("Surface")
            rep.ColorArrayName = ["POINTS", ""]
            rep.AmbientColor = rep.DiffuseColor = [0.3, 0.58, 0.92]
        else:
            rep.SetRepresentationType("Points")
            rep.PointSize = 2
            if color in reader.PointData.keys():
                ColorBy(rep, ("POINTS", color))
                # one colour range for all frames: the first frame's, kept
                rep.RescaleTransferFunctionToDataRange(True, False)
                GetColorTransferFunction(color).AutomaticRescaleRangeMode = "Never"
            else:
                ColorBy(rep, None)
                rep.AmbientColor = rep.DiffuseColor = [0.2, 0.4, 0.8]
        tank = Show(Box(Center=centre, XLength=hi[0] - lo[0], YLength=hi[1] - lo[1],
                        ZLength=max(hi[2] - lo[2], 1e-6)), view)
        tank.SetRepresentationType("Outline")
        tank.AmbientColor = tank.DiffuseColor = [0.5, 0.5, 0.5]
        caption = Show(Text(Text=title), view)
        caption.FontSize = 13
        caption.Color = [0, 0, 0]
        caption.WindowLocation = "Upper Center"
        cam = view.GetActiveCamera()
        dist, back = camera_distance(lo, hi, centre)
        cam.SetFocalPoint(*centre)
        cam.SetPosition(*[centre[a] + dist * back[a] for a in range(3)])
        cam.SetViewAngle(24)
        cam.SetViewUp(0, 1, 0)
        steps = list(reader.TimestepValues or [0.0])
        for k in range(n):
            view.ViewTime = steps[min(k, len(steps) - 1)]
            png = os.path.join(tmp, f"p{p}_{k:05d}.png")
            SaveScreenshot(png, view, ImageResolution=[W, H])
            if k in (0, n - 1) and drawn_pixels(png) < 100:
                sys.exit(f"video.py: {d}: frame {k} came out blank")
        Delete(view)
    cmd = ["ffmpeg", "-v", "error", "-y"]
    for p in range(len(panels)):
        cmd += ["-framerate", str(fps), "-i", os.path.join(tmp, f"p{p}_%05d.png")]
    stack = "".join(f"[{p}:v]" for p in range(len(panels)))
    filt = f"{stack}hstack=inputs={len(panels)}[v]" if len(panels) > 1 else "[0:v]copy[v]"
    part = out + ".part.mp4"
    cmd += ["-filter_complex", filt, "-map", "[v]", "-c:v", "libx264", "-pix_fmt", "yuv420p",
            "-crf", "20", part]
    subprocess.run(cmd, check=True)
    os.replace(part, out)
    print(f"video.py: {out}: {n} frames of {len(panels)} panels at {fps} fps")
finally:
    shutil.rmtree(tmp, ignore_errors=True)
