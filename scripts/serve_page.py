#!/usr/bin/env python3
"""Drive `defo-train serve`'s page in headless Chromium and collect what the page reports.

    serve_page.py DEFO_TRAIN MODEL bench [N [QUERY]]    # min / median / max of the timings (QUERY: render=ray)
    serve_page.py DEFO_TRAIN MODEL shot OUT.png ALPHA [T [WxH [QUERY]]]   # a front view of α at time node T
    serve_page.py DEFO_TRAIN MODEL load                 # the page loads without errors
    serve_page.py DEFO_TRAIN MODEL page OUT.png [QUERY]  # Chromium's screenshot of the whole page
    serve_page.py DEFO_TRAIN MODEL drag [SECONDS [HZ]]   # a slider dragged with real mouse events

`drag` drives the page through Chromium's DevTools protocol (Input.dispatchMouseEvent: press on
the first slider's thumb, moves posted at HZ (default 60) sweeping it back and forth for SECONDS
(default 5), release) and reports what the page presented meanwhile: pictures per second during the drag,
the longest gap, and each picture's lag behind the slider (from the input event that set the α it
shows to the readPixels-fenced draw), against the page's own request times (request sent to
picture presented).

The server prints the page's URL first, then one JSON line per report the page posts
(`/report`): `loaded`, `error`, `bench`, `shot`. Chromium runs with SwiftShader's WebGL2, so this
works without a GPU. Exit status 1 on any page error or console error, 2 on a timeout.
"""
import base64
import json
import os
import queue
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
import urllib.parse
import urllib.request


def chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    sys.exit("serve_page.py: no chromium on PATH (Debian: apt-get install chromium)")


def headless(profile, size, *extra):
    """Chromium's command line: headless, SwiftShader's WebGL2 (no GPU), its own profile."""
    return [chromium(), "--headless", "--no-sandbox", "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", "--no-first-run",
            "--user-data-dir=" + profile, "--window-size=" + size, *extra]


def serve(tool, model, stderr=subprocess.PIPE):
    """`defo-train serve` on a free loopback port, quiet (its stdout: the URL, then reports)."""
    return subprocess.Popen([tool, "serve", "--model", model, "--port", "0", "--quiet"],
                            stdout=subprocess.PIPE, stderr=stderr, text=True)


def stop(browser, server, profile):
    """Ends the browser and the server and removes the browser's profile."""
    for p in (browser, server):
        if p and p.poll() is None:
            p.kill()
            p.wait()
    shutil.rmtree(profile, ignore_errors=True)


def run(tool, model, query, want, timeout, size="1280,800"):
    server = serve(tool, model)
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
            headless(profile, size, "--disable-gpu-vsync", "--enable-logging=stderr", "--v=0",
                     url + "?" + query),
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
        stop(browser, server, profile)


class DevTools:
    """A minimal DevTools-protocol client over a WebSocket (RFC 6455; the standard library only)."""

    def __init__(self, ws_url):
        u = urllib.parse.urlparse(ws_url)
        self.sock = socket.create_connection((u.hostname, u.port), timeout=60)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET {u.path} HTTP/1.1\r\nHost: {u.hostname}:{u.port}\r\n"
                           "Upgrade: websocket\r\nConnection: Upgrade\r\n"
                           f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
        self.buf = b""
        while b"\r\n\r\n" not in self.buf:
            self.buf += self._recv()
        head, self.buf = self.buf.split(b"\r\n\r\n", 1)
        if b" 101 " not in head.split(b"\r\n", 1)[0]:
            sys.exit("serve_page.py: DevTools refused the WebSocket: " + head.decode(errors="replace"))
        self.next_id = 0

    def _recv(self):
        chunk = self.sock.recv(1 << 16)
        if not chunk:
            raise EOFError("DevTools closed the connection")
        return chunk

    def _take(self, n):
        while len(self.buf) < n:
            self.buf += self._recv()
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def _send(self, op, data):
        n, mask = len(data), os.urandom(4)
        head = bytes([0x80 | op]) + (bytes([0x80 | n]) if n < 126 else
                                    bytes([0x80 | 126]) + struct.pack(">H", n) if n < 1 << 16 else
                                    bytes([0x80 | 127]) + struct.pack(">Q", n))
        self.sock.sendall(head + mask + bytes(b ^ mask[i & 3] for i, b in enumerate(data)))

    def _message(self):
        parts = b""
        while True:
            b0, b1 = self._take(2)
            n = b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._take(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._take(8))[0]
            payload = self._take(n)
            op = b0 & 0x0F
            if op == 9:
                self._send(10, payload)
                continue
            if op == 8:
                raise EOFError("DevTools closed the connection")
            parts += payload
            if b0 & 0x80:
                return json.loads(parts)

    def post(self, method, **params):
        """Sends a command without waiting for its answer (the next `call` skips it)."""
        self.next_id += 1
        self._send(1, json.dumps({"id": self.next_id, "method": method, "params": params}).encode())

    def call(self, method, **params):
        self.next_id += 1
        self._send(1, json.dumps({"id": self.next_id, "method": method, "params": params}).encode())
        while True:
            m = self._message()
            if m.get("id") == self.next_id:
                if "error" in m:
                    raise RuntimeError(f"{method}: {m['error']}")
                return m.get("result", {})

    def eval(self, expr):
        r = self.call("Runtime.evaluate", expression=expr, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expr}: {r['exceptionDetails']}")
        return r["result"].get("value")


def drag(tool, model, seconds, hz):
    server = serve(tool, model)
    profile = tempfile.mkdtemp(prefix="serve-page-")
    browser = None
    try:
        url = server.stdout.readline().strip()
        if not url.startswith("http"):
            sys.exit("serve_page.py: the server did not start: " + server.stderr.read())
        browser = subprocess.Popen(
            headless(profile, "1280,800", "--remote-debugging-port=0", "about:blank"),
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        port_file = os.path.join(profile, "DevToolsActivePort")
        deadline = time.time() + 60
        while not os.path.exists(port_file) or os.path.getsize(port_file) == 0:
            if time.time() > deadline:
                sys.exit("serve_page.py: Chromium wrote no DevToolsActivePort")
            time.sleep(0.05)
        port = open(port_file).read().split()[0]
        targets = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list"))
        page = next(t for t in targets if t["type"] == "page")
        dt = DevTools(page["webSocketDebuggerUrl"])
        dt.call("Page.enable")
        dt.call("Page.navigate", url=url)
        deadline = time.time() + 120
        while not dt.eval("typeof window.dragLog === 'function' && presented.length > 0"):
            if time.time() > deadline:
                sys.exit("serve_page.py: the page drew no first picture")
            time.sleep(0.1)
        time.sleep(1.0)  # the whole grid of the first α, and a few playback frames
        r = dt.eval("JSON.stringify(document.getElementById('p0').getBoundingClientRect())")
        box = json.loads(r)
        thumb = 8  # half of Chromium's range thumb: the track runs from left + 8 to right - 8
        x_of = lambda v: box["left"] + thumb + v * (box["width"] - 2 * thumb)
        y = box["top"] + box["height"] / 2
        v0 = float(dt.eval("document.getElementById('p0').value"))
        # the moves are posted at the mouse's pace, not after the page handled the last one (a
        # real mouse does not wait for the page either); press and release wait
        mouse = lambda kind, x, send=dt.call: send(
            "Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left",
            buttons=1 if kind != "mouseReleased" else 0, clickCount=1)
        mouse("mousePressed", x_of(v0))
        start = time.perf_counter()
        moves = 0
        while True:
            t = time.perf_counter() - start
            if t >= seconds:
                break
            # a triangle wave over [0.1, 0.9], one sweep per 2.5 s, from where the thumb was
            phase = (t / 2.5 + 0.0) % 2.0
            v = 0.1 + 0.8 * (phase if phase < 1 else 2 - phase)
            mouse("mouseMoved", x_of(v), dt.post)
            moves += 1
            time.sleep(max(0.0, start + moves / hz - time.perf_counter()))
        mouse("mouseReleased", x_of(v))
        # the last α's picture (and its whole grid): up to 10 s on a loaded machine
        deadline = time.time() + 10
        while time.time() < deadline and not dt.eval("S.genKey === alphaKey(S.alpha) && !inFlight"):
            time.sleep(0.1)
        log = json.loads(dt.eval("dragLog()"))
        final = dt.eval("alphaKey(S.alpha)")
        shown = dt.eval("S.genKey")
    finally:
        stop(browser, server, profile)
    inputs, presented = log["inputs"], log["presented"]
    if not inputs:
        sys.exit("serve_page.py: the mouse moves reached no slider input event")
    t_first, t_last = inputs[0][0], inputs[-1][0]
    # a picture's lag: from the latest input event before it that set the α it shows (the sweep
    # passes each slider position more than once)
    def set_at(k, t):
        times = [ti for ti, ki in inputs if ki == k and ti <= t]
        return times[-1] if times else None
    moved_on = sum(1 for t, _, m in presented if t_first <= t <= t_last and m)
    during = [(t, k) for t, k, _ in presented if t_first <= t <= t_last]
    lags = sorted(t - set_at(k, t) for t, k in during if set_at(k, t) is not None)
    times = [t_first] + [t for t, _ in during] + [t_last]
    gaps = sorted(b - a for a, b in zip(times, times[1:]))
    req = sorted(log["requests"])
    med = lambda xs: xs[len(xs) // 2] if xs else float("nan")
    res = {
        "kind": "drag", "seconds": (t_last - t_first) / 1000, "mouse_moves": moves,
        "input_events": len(inputs), "pictures_during_drag": len(during),
        "pictures_per_s": len(during) / max(1e-9, (t_last - t_first) / 1000),
        "longest_gap_ms": gaps[-1] if gaps else None,
        "lag_ms": {"median": med(lags), "max": lags[-1] if lags else None},
        "request_to_picture_ms_median": med(req),
        "lag_within_2_requests": sum(1 for l in lags if l <= 2 * med(req)) / max(1, len(lags)),
        "stale_pictures": sum(1 for t, k in during if set_at(k, t) is None),
        # drawn although the slider had moved on meanwhile (the page used to drop these)
        "drawn_after_slider_moved": moved_on,
        "final_alpha_shown": final == shown,
    }
    return res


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
        for k in ("click_ms", "request_ms", "generate_ms", "upload_draw_ms", "mesh_ms", "whole_sdf_ms",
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
        server = serve(tool, model, stderr=subprocess.DEVNULL)
        profile = tempfile.mkdtemp(prefix="serve-page-")
        try:
            url = server.stdout.readline().strip()
            subprocess.run(headless(profile, "1100,640", "--virtual-time-budget=8000",
                                    "--screenshot=" + os.path.abspath(out), f"{url}?stats=0&{query}"),
                           check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=120)
        finally:
            server.kill()
            shutil.rmtree(profile, ignore_errors=True)
        print(out)
        return
    elif mode == "drag":
        seconds = float(sys.argv[4]) if len(sys.argv) > 4 else 5.0
        hz = float(sys.argv[5]) if len(sys.argv) > 5 else 60.0
        r = drag(tool, model, seconds, hz)
        print(json.dumps(r))
        print(f"drag {r['seconds']:.1f} s, {r['input_events']} input events: {r['pictures_during_drag']} pictures "
              f"({r['pictures_per_s']:.1f} per second), longest gap {r['longest_gap_ms']:.0f} ms, lag behind the "
              f"slider median {r['lag_ms']['median']:.0f} / max {r['lag_ms']['max']:.0f} ms "
              f"({100 * r['lag_within_2_requests']:.0f}% within 2 requests' time; request to picture median "
              f"{r['request_to_picture_ms_median']:.0f} ms); final α shown: {r['final_alpha_shown']}")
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
