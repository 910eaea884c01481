# Renders sequences side by side, frame by frame, with one camera, into an MP4 (ParaView for the
# pictures, ffmpeg for the video):
#
#   xvfb-run -a pvpython scripts/video.py OUT.mp4 [--fps 10] [--color ARRAY] TITLE=SEQ_DIR ...
#
# Each SEQ_DIR is a sequence written with --vtk (frame_%05d.vtp); panels show their points,
# coloured by ARRAY (default: source, the input point each output point came from; a panel
# without that array is drawn in one colour), titled TITLE, for the frames every panel has. The
# camera looks at the first panel's domain (meta.json, drawn as a grey box) from the front, a
# little from above.
# Exits 1 when a panel has no frames or a picture comes out blank.
import glob
import json
import os
import shutil
import subprocess
import sys
import tempfile

from pvutil import drawn_pixels, white_view
from paraview.simple import (Box, ColorBy, Delete, GetColorTransferFunction,
                             SaveScreenshot, SetActiveView, Show, Text, XMLPolyDataReader)

args = sys.argv[1:]
out = args.pop(0)
fps, color = 10, "source"
while args and args[0].startswith("--"):
    flag = args.pop(0)
    if flag == "--fps":
        fps = int(args.pop(0))
    elif flag == "--color":
        color = args.pop(0)
    else:
        sys.exit(f"video.py: unknown flag {flag}")
panels = [a.split("=", 1) for a in args]
if not panels or any(len(p) != 2 for p in panels):
    sys.exit("video.py: give panels as TITLE=SEQ_DIR")

frames = []
for title, d in panels:
    f = sorted(glob.glob(os.path.join(d, "frame_*.vtp")))
    if not f:
        sys.exit(f"video.py: {d}: no frame_*.vtp (write the sequence with --vtk)")
    frames.append(f)
n = min(len(f) for f in frames)
with open(os.path.join(panels[0][1], "meta.json")) as f:
    meta = json.load(f)
lo = meta["domain_min"] + [0.0] * (3 - len(meta["domain_min"]))
hi = meta["domain_max"] + [0.0] * (3 - len(meta["domain_max"]))
centre = [(a + b) / 2 for a, b in zip(lo, hi)]
size = max(b - a for a, b in zip(lo, hi))

tmp = tempfile.mkdtemp(prefix="liquid-video-")
W, H = 480, 360
try:
    for p, ((title, d), files) in enumerate(zip(panels, frames)):
        view = white_view(W, H)
        SetActiveView(view)
        reader = XMLPolyDataReader(FileName=files[:n])
        rep = Show(reader, view)
        rep.SetRepresentationType("Points")
        rep.PointSize = 2
        names = reader.PointData.keys()
        if color in names:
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
        cam.SetFocalPoint(*centre)
        cam.SetPosition(centre[0], centre[1] + 0.45 * size, centre[2] + 1.9 * size)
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
