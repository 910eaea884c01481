#!/usr/bin/env python3
"""Drive `defo-train serve`'s page in headless Chromium and collect what the page reports.

    serve_page.py DEFO_TRAIN MODEL bench [N [QUERY]]    # min / median / max of the timings (QUERY: render=ray)
    serve_page.py DEFO_TRAIN MODEL shot OUT.png ALPHA [T [WxH [QUERY]]]   # a front view of α at time node T
    serve_page.py DEFO_TRAIN MODEL load                 # the page loads without errors
    serve_page.py DEFO_TRAIN MODEL page OUT.png [QUERY]  # Chromium's screenshot of the whole page

The server prints the page's URL first, then one JSON line per report the page posts
(`/report`): `loaded`, `error`, `bench`, `shot`. Chromium runs with SwiftShader's WebGL2, so this
works without a GPU. Exit status 1 on any page error or console error, 2 on a timeout.
"""
import base64
import json
import os
import queue
import shutil
import subprocess
import sys
import tempfile
import threading
import time


def chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    sys.exit("serve_page.py: no chromium on PATH (Debian: apt-get install chromium)")


def run(tool, model, query, want, timeout, size="1280,800"):
    server = subprocess.Popen(
        [tool, "serve", "--model", model, "--port", "0", "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = queue.Queue()

    def pump(stream, tag):
        for line in stream:
            lines.put((tag, line.rstrip("\n")))
        lines.put((tag, None))

    threading.Thread(target=pump, args=(server.stdout, "server"), daemon=True).start()
    browser = None
    profile = tempfile.mkdtemp(prefix="serve-page-")
    errors, reports = [], []
    try:
        tag, url = lines.get(timeout=120)
        if url is None or not url.startswith("http"):
            sys.exit("serve_page.py: the server did not start: " + server.stderr.read())
        browser = subprocess.Popen(
            [chromium(), "--headless", "--no-sandbox", "--use-angle=swiftshader",
             "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", "--disable-gpu-vsync",
             "--no-first-run", "--user-data-dir=" + profile, "--window-size=" + size,
             "--enable-logging=stderr", "--v=0", url + "?" + query],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        threading.Thread(target=pump, args=(browser.stderr, "browser"), daemon=True).start()
        deadline = time.time() + timeout
        while True:
            left = deadline - time.time()
            if left <= 0:
                print("serve_page.py: timed out waiting for", want, file=sys.stderr)
                for e in errors:
                    print("  page error:", e, file=sys.stderr)
                sys.exit(2)
            try:
                tag, line = lines.get(timeout=left)
            except queue.Empty:
                continue
            if line is None:
                continue
            if tag == "browser":
                # console messages that are errors (Chromium's own GPU chatter is not the page's)
                if "CONSOLE" in line and ("Uncaught" in line or "rror" in line):
                    errors.append(line)
                continue
            try:
                r = json.loads(line)
            except ValueError:
                continue
            if r.get("kind") == "error":
                errors.append(r.get("message"))
            reports.append(r)
            if r.get("kind") == want:
                return r, errors, reports
    finally:
        for p in (browser, server):
            if p and p.poll() is None:
                p.kill()
                p.wait()
        shutil.rmtree(profile, ignore_errors=True)


def main():
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    tool, model, mode = sys.argv[1:4]
    if mode == "bench":
        n = int(sys.argv[4]) if len(sys.argv) > 4 else 100
        extra = "&" + sys.argv[5] if len(sys.argv) > 5 else ""   # e.g. render=ray
        r, errors, _ = run(tool, model, f"bench={n}{extra}", "bench", timeout=60 + 2 * n)
        print(json.dumps(r))
        print(f"{'stage':<22} {'min':>9} {'median':>9} {'max':>9}   (ms, {n} α changes, {r['dims']})")
        for k in ("drag_ms", "request_ms", "generate_ms", "upload_draw_ms", "mesh_ms", "whole_sdf_ms",
                  "playback_frame_ms", "playback_mesh_ms"):
            s = r.get(k)
            if not s:
                continue
            print(f"{k:<22} {s['min']:9.1f} {s['median']:9.1f} {s['max']:9.1f}")
        print(f"playback bound {r['playback_fps_bound']:.0f} fps (frame work), requestAnimationFrame {r['raf_fps']:.0f} fps; {r['render']} on {r['renderer']}, antialias {r.get('antialias')}, canvas {r['canvas']}")
    elif mode == "shot":
        out, alpha = sys.argv[4], sys.argv[5]
        t = sys.argv[6] if len(sys.argv) > 6 else "0"
        size = sys.argv[7] if len(sys.argv) > 7 else "512x512"
        extra = "&" + sys.argv[8] if len(sys.argv) > 8 else ""   # e.g. render=ray
        w, h = size.split("x")
        q = f"shot=1&view=front&lines=0&alpha={alpha}&t={t}&size={size}{extra}"
        r, errors, _ = run(tool, model, q, "shot", timeout=120, size=f"{int(w) + 40},{int(h) + 40}")
        with open(out, "wb") as f:
            f.write(base64.b64decode(r["png"].split(",", 1)[1]))
        print(json.dumps({k: v for k, v in r.items() if k != "png"}))
    elif mode == "page":
        # a picture of the whole page (README's), Chromium's own screenshot after 8 s of
        # virtual time; QUERY sets the state, e.g. alpha=0.3,0.6,0.2&t=14&overlay=psi0
        out = sys.argv[4]
        query = sys.argv[5] if len(sys.argv) > 5 else ""
        server = subprocess.Popen([tool, "serve", "--model", model, "--port", "0", "--quiet"],
                                  stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        profile = tempfile.mkdtemp(prefix="serve-page-")
        try:
            url = server.stdout.readline().strip()
            subprocess.run([chromium(), "--headless", "--no-sandbox", "--use-angle=swiftshader",
                            "--enable-unsafe-swiftshader", "--user-data-dir=" + profile,
                            "--window-size=1100,640", "--virtual-time-budget=8000",
                            "--screenshot=" + os.path.abspath(out), f"{url}?stats=0&{query}"],
                           check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=120)
        finally:
            server.kill()
            shutil.rmtree(profile, ignore_errors=True)
        print(out)
        return
    elif mode == "load":
        r, errors, _ = run(tool, model, "", "loaded", timeout=120)
        # give late errors (first draws) a moment
        print(json.dumps(r))
    else:
        sys.exit(__doc__)
    if errors:
        for e in errors:
            print("page error:", e, file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
