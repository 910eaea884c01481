//! `defo-train serve`: the HTTP contract (page, model info, SDFs equal to `generate`'s, 400s,
//! concurrency, a client that goes away, loopback) and, with Chromium, the page itself: it
//! loads without errors, and its front-view pictures of two α show the silhouettes of the SDFs
//! `generate` writes (scripts/serve_page.py). Chromium is optional unless
//! LIQUID_REQUIRE_CHROMIUM=1 (as .ci/run sets).
use super::{bin, have, ok_json, required, run_tool, workdir};
use liquid::defo::serve::{decode, WIRE_HEADER};
use liquid::io::grid::{read_grid, write_grid};
use liquid::{Grid, Grid4};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;

/// A drop of radius 0.12 + 0.08·α2 at x = 0.3 + 0.4·α1 falling over a basin, as 24³ × 6
/// space-time SDFs on a 3 × 3 sweep.
fn sample(a: [f64; 2]) -> Grid4 {
    let n = 24;
    let h = 1.0 / (n - 1) as f64;
    Grid::from_fn([n, n, n, 6], [0.0; 4], [h, h, h, 0.1], |p| {
        let (cx, cy, r) = (0.3 + 0.4 * a[0], 0.7 - 0.6 * p[3], 0.12 + 0.08 * a[1]);
        let drop = ((p[0] - cx).powi(2) + (p[1] - cy).powi(2) + (p[2] - 0.5).powi(2)).sqrt() - r;
        drop.min(p[1] - 0.15) as f32
    })
    .unwrap()
}

/// The synthetic 4D model, built once for every test of this file.
pub(super) fn model() -> &'static Path {
    static MODEL: OnceLock<PathBuf> = OnceLock::new();
    MODEL.get_or_init(|| {
        // shared by the tests of this file and others: kept (.ci/run clears old ones)
        let d = workdir("serve-model").keep();
        let sdfs = d.join("sdfs");
        std::fs::create_dir_all(&sdfs).unwrap();
        for i in 0..3 {
            for j in 0..3 {
                let a = [i as f64 / 2.0, j as f64 / 2.0];
                let f = sdfs.join(format!("run_{:05}.npz", 3 * i + j));
                write_grid(&f, &sample(a), Some(&a)).unwrap();
            }
        }
        std::fs::write(
            sdfs.join("parameters.json"),
            r#"{"params": [{"name": "drop_x", "at_0": 0.3, "at_1": 0.7},
                           {"name": "drop_size", "at_0": 0.12, "at_1": 0.2}],
                "domain_min": [0, 0, 0], "domain_max": [1, 1, 1], "obstacles": []}"#,
        )
        .unwrap();
        for step in [
            &[
                "endpoints",
                "--corners-from",
                "sdfs",
                "--res",
                "12",
                "-o",
                "defos",
                "-q",
            ][..],
            &["align", "defos", "-o", "aligned", "-q"],
        ] {
            ok_json(&run_tool("optical-flow-defo", &d, step));
        }
        ok_json(&run_tool(
            "defo-train",
            &d,
            &[
                "fit",
                "sdfs",
                "--psi0",
                "sdfs/run_00000.npz",
                "--aligned",
                "aligned",
                "-o",
                "model",
                "--steps-param",
                "30",
                "--steps-defo",
                "10",
                "--batch",
                "2",
                "--val-fraction",
                "0.2",
                "-q",
            ],
        ));
        d.join("model")
    })
}

/// The SDF `defo-train generate` writes for `alpha` (in `d`).
fn generated(d: &Path, alpha: &str) -> Grid4 {
    let m = model().to_str().unwrap();
    let args = [
        "generate", "--model", m, "--alpha", alpha, "-o", "g.npz", "-q",
    ];
    ok_json(&run_tool("defo-train", d, &args));
    let g = read_grid(&d.join("g.npz")).unwrap().grid;
    g.as_dim::<4>().unwrap().clone()
}

/// A running server; killed when dropped.
struct Server {
    child: Child,
    addr: String,
}

impl Server {
    fn start(extra: &[&str]) -> Server {
        Self::start_model(model().as_os_str(), extra)
    }

    fn start_model(model: &std::ffi::OsStr, extra: &[&str]) -> Server {
        let mut child = Command::new(bin("defo-train"))
            .args(["serve", "--model"])
            .arg(model)
            .args(["--port", "0", "-q"])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut line = String::new();
        BufReader::new(child.stdout.as_mut().unwrap())
            .read_line(&mut line)
            .unwrap();
        let addr = line
            .trim()
            .strip_prefix("http://")
            .and_then(|a| a.strip_suffix('/'))
            .unwrap_or_else(|| panic!("the first line is the URL: {line:?}"))
            .to_string();
        Server { child, addr }
    }

    /// One HTTP/1.0 request: (status, body).
    fn request(&self, method: &str, path: &str) -> (u16, Vec<u8>) {
        let mut s = TcpStream::connect(&self.addr).unwrap();
        write!(
            s,
            "{method} {path} HTTP/1.0\r\nHost: 127.0.0.1\r\nContent-Length: 0\r\n\r\n"
        )
        .unwrap();
        let mut all = Vec::new();
        s.read_to_end(&mut all).unwrap();
        let split = all
            .windows(4)
            .position(|w| w == b"\r\n\r\n")
            .expect("a response");
        let head = String::from_utf8_lossy(&all[..split]).to_string();
        let status = head.split(' ').nth(1).unwrap().parse().unwrap();
        (status, all[split + 4..].to_vec())
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).to_string()
}

#[test]
fn the_server_answers_the_page_the_model_and_sdfs_equal_to_generate() {
    let srv = Server::start(&[]);
    assert!(
        srv.addr.starts_with("127.0.0.1:"),
        "loopback by default: {}",
        srv.addr
    );
    let (st, page) = srv.request("GET", "/");
    assert_eq!(st, 200);
    assert!(text(&page).contains("<script src=\"/app.js\">"));
    let (st, js) = srv.request("GET", "/app.js");
    assert!(st == 200 && text(&js).contains("webgl2"));
    let (st, info) = srv.request("GET", "/model");
    assert_eq!(st, 200);
    let info: serde_json::Value = serde_json::from_slice(&info).unwrap();
    assert_eq!(info["n_params"], 2);
    assert_eq!(info["space"], 3);
    assert_eq!(info["dims"], serde_json::json!([24, 24, 24, 6]));
    assert_eq!(info["parameters"]["params"][1]["name"], "drop_size");
    assert_eq!(info["samples"].as_array().unwrap().len(), 9);
    // no absolute path of the machine reaches the page
    let abs = std::fs::canonicalize(model()).unwrap();
    let info_text = info.to_string();
    assert!(
        !info_text.contains(abs.to_str().unwrap()) && !info_text.contains("/tmp/"),
        "{info_text}"
    );
    assert_eq!(srv.request("GET", "/favicon.ico").0, 200);

    // the SDF of α as generate writes it, one byte per node within half a quantisation step
    let d = workdir("serve-generate");
    let g = generated(&d, "0.25,0.75");
    let g = &g;
    let (st, body) = srv.request("GET", "/sdf?alpha=0.25%2C0.75&client=t");
    assert_eq!(st, 200, "{}", text(&body));
    assert_eq!(body.len(), WIRE_HEADER + g.num_nodes());
    let band = f32::from_le_bytes(body[60..64].try_into().unwrap()) as f64;
    for (k, &v) in g.data().iter().enumerate() {
        let back = decode(body[WIRE_HEADER + k], band);
        let want = (v as f64).clamp(-band, band);
        assert!(
            (back - want).abs() <= 0.5 * band / 127.5 + 1e-6,
            "node {k}: {v} vs {back}"
        );
    }
    // one time node first (the page's answer to a drag), then the rest: the node's bytes are
    // the whole grid's, and the whole grid after a node is the one made at once
    let per = 24 * 24 * 24;
    for (k, then_whole) in [(3usize, true), (0, false), (5, true)] {
        let (st, sl) = srv.request("GET", &format!("/slice?alpha=0.25,0.75&t={k}&client=t"));
        assert_eq!((st, sl.len()), (200, WIRE_HEADER + per), "{}", text(&sl));
        assert_eq!(&sl[24..28], &1u32.to_le_bytes(), "one time node");
        let t0 = f32::from_le_bytes(sl[40..44].try_into().unwrap());
        assert!((t0 - (k as f32) * 0.1).abs() < 1e-6, "its time: {t0}");
        assert!(
            sl[WIRE_HEADER..] == body[WIRE_HEADER + k * per..WIRE_HEADER + (k + 1) * per],
            "time node {k} differs from the whole grid's"
        );
        if then_whole {
            let (st, whole) = srv.request("GET", "/sdf?alpha=0.25,0.75&client=t");
            assert!(st == 200 && whole == body, "the whole grid after node {k}");
        }
    }
    // the rest made after a first node (fill_time) equals the whole method at once (generate):
    // α2's node, then α2 whole; then another α whole, and α2 whole again (no cache, no begun α)
    let (_, n2) = srv.request("GET", "/slice?alpha=0.6,0.3&t=4&client=t");
    let (_, rest) = srv.request("GET", "/sdf?alpha=0.6,0.3&client=t");
    let (_, other) = srv.request("GET", "/sdf?alpha=0.5,0.5&client=t");
    let (_, at_once) = srv.request("GET", "/sdf?alpha=0.6,0.3&client=t");
    assert_eq!(rest.len(), body.len());
    assert!(
        rest == at_once,
        "the rest after a node differs from the whole method"
    );
    assert!(rest != other && rest != body);
    assert!(n2[WIRE_HEADER..] == rest[WIRE_HEADER + 4 * per..WIRE_HEADER + 5 * per]);
    let (st, m) = srv.request("GET", "/slice?alpha=0.5,0.5&t=6");
    assert!(
        st == 400 && text(&m).contains("time node 0..5"),
        "{}",
        text(&m)
    );
    // the reference of a sample and ψ0 in the same format
    let (st, r) = srv.request("GET", "/sample?index=0");
    assert!(st == 200 && r.len() == body.len());
    let (st, p) = srv.request("GET", "/psi0");
    assert!(st == 200 && p.len() == body.len());
}

#[test]
fn bad_requests_get_4xx_with_a_message_and_the_server_survives_them() {
    let srv = Server::start(&[]);
    for (path, status, what) in [
        ("/sdf", 400, "missing alpha"),
        ("/sdf?alpha=0.5", 400, "1 entries, the model has 2"),
        ("/sdf?alpha=0.5,abc", 400, "'abc' is not a number"),
        ("/sdf?alpha=0.5,1.5", 400, "outside [0, 1]"),
        ("/sdf?alpha=nan,0.5", 400, "outside [0, 1]"),
        ("/sample?index=99", 404, "no sample 99"),
        ("/sample?index=-1", 400, "index=K"),
        ("/nothing", 404, "no such page"),
    ] {
        let (st, body) = srv.request("GET", path);
        assert_eq!(st, status, "{path}: {}", text(&body));
        assert!(text(&body).contains(what), "{path}: {}", text(&body));
    }
    assert_eq!(srv.request("POST", "/sdf?alpha=0.5,0.5").0, 405);

    // concurrent clients all get their SDF
    let n = WIRE_HEADER + 24 * 24 * 24 * 6;
    std::thread::scope(|s| {
        let hs: Vec<_> = (0..8)
            .map(|i| {
                let srv = &srv;
                s.spawn(move || {
                    for k in 0..3 {
                        let a = format!(
                            "/sdf?alpha={},{}&client=c{i}x{k}",
                            i as f64 / 8.0,
                            k as f64 / 3.0
                        );
                        let (st, b) = srv.request("GET", &a);
                        assert_eq!((st, b.len()), (200, n), "{a}");
                    }
                })
            })
            .collect();
        for h in hs {
            h.join().unwrap();
        }
    });
    // clients that go away mid-request and mid-response
    for _ in 0..4 {
        let mut s = TcpStream::connect(&srv.addr).unwrap();
        write!(s, "GET /sdf?alpha=0.1,0.9 HTTP/1.0\r\n\r\n").unwrap();
        let mut some = [0u8; 100];
        let _ = s.read(&mut some);
        drop(s);
        let mut s = TcpStream::connect(&srv.addr).unwrap();
        write!(s, "GET /sdf?alp").unwrap();
        drop(s);
    }
    let (st, b) = srv.request("GET", "/sdf?alpha=0.5,0.5");
    assert_eq!((st, b.len()), (200, n));
}

/// One raw request on a fresh connection: the status of the answer (0 when none came).
fn raw_status(addr: &str, req: &[u8]) -> u16 {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(std::time::Duration::from_secs(20)))
        .unwrap();
    let _ = s.write_all(req);
    let mut all = Vec::new();
    let _ = s.read_to_end(&mut all);
    let head = String::from_utf8_lossy(&all);
    head.split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0)
}

/// Issue 38.3: one request claiming a body of 10^18 bytes killed the server (exit 134, an
/// allocation of that size); every size a request claims is bounded, foreign Host names are
/// refused (DNS rebinding), and the server answers normally afterwards.
#[test]
fn the_server_bounds_every_size_a_request_claims_and_refuses_foreign_hosts() {
    let srv = Server::start(&[]);
    let a = srv.addr.as_str();
    let huge = "Content-Length: 1000000000000000000\r\n";
    for (req, want) in [
        (
            format!("GET /sdf?alpha=0.5,0.5 HTTP/1.1\r\nHost: localhost\r\n{huge}\r\n"),
            413,
        ),
        (
            format!("POST /report HTTP/1.1\r\nHost: localhost\r\n{huge}\r\n"),
            413,
        ),
        (format!("PUT /nothing HTTP/1.0\r\n{huge}\r\n"), 413),
        (
            format!(
                "POST /report HTTP/1.1\r\nHost: localhost\r\nContent-Length: {}\r\n\r\n",
                17 << 20
            ),
            413,
        ),
        (
            format!(
                "GET /{} HTTP/1.1\r\nHost: localhost\r\n\r\n",
                "a".repeat(20_000)
            ),
            414,
        ),
        (
            format!(
                "GET / HTTP/1.1\r\nHost: localhost\r\nX: {}\r\n\r\n",
                "b".repeat(100_000)
            ),
            431,
        ),
        (
            format!(
                "GET / HTTP/1.1\r\nHost: localhost\r\n{}\r\n",
                "X-A: 1\r\n".repeat(500)
            ),
            431,
        ),
        (
            "GET / HTTP/1.1\r\nHost: localhost\r\nTransfer-Encoding: chunked\r\n\r\n".into(),
            411,
        ),
        (
            "GET /model HTTP/1.1\r\nHost: attacker.example\r\n\r\n".into(),
            421,
        ),
        (
            "GET /model HTTP/1.1\r\nHost: attacker.example:8470\r\n\r\n".into(),
            421,
        ),
        ("GET /model HTTP/1.1\r\n\r\n".into(), 400),
        (
            "GET /model HTTP/1.1\r\nHost: localhost:8470\r\nConnection: close\r\n\r\n".into(),
            200,
        ),
        (
            format!("GET /model HTTP/1.1\r\nHost: {a}\r\nConnection: close\r\n\r\n"),
            200,
        ),
    ] {
        assert_eq!(
            raw_status(a, req.as_bytes()),
            want,
            "{}",
            &req[..req.len().min(60)]
        );
    }
    // a body sent with a request is read and the answer comes; the report is printed as one line
    let body = "line one\nline two";
    let req = format!(
        "POST /report HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    assert_eq!(raw_status(a, req.as_bytes()), 204);
    let (st, b) = srv.request("GET", "/sdf?alpha=0.5,0.5");
    assert_eq!((st, b.len()), (200, WIRE_HEADER + 24 * 24 * 24 * 6));
}

#[test]
fn serve_refuses_a_bad_model_and_a_busy_port_with_one_line() {
    let d = workdir("serve-bad");
    let out = run_tool("defo-train", &d, &["serve", "--model", "nowhere"]);
    super::fails_with("defo-train", &out, 1, "nowhere/model.json");
    let srv = Server::start(&[]);
    let port = srv.addr.rsplit(':').next().unwrap();
    let out = run_tool(
        "defo-train",
        &d,
        &[
            "serve",
            "--model",
            model().to_str().unwrap(),
            "--port",
            port,
        ],
    );
    super::fails_with("defo-train", &out, 2, "cannot listen on 127.0.0.1");
}

/// Whether headless Chromium can run the page checks (required under LIQUID_REQUIRE_CHROMIUM=1).
fn chromium() -> bool {
    if have("chromium", &["--version"]) && have("python3", &["--version"]) {
        return true;
    }
    assert!(
        !required("LIQUID_REQUIRE_CHROMIUM"),
        "chromium is required (LIQUID_REQUIRE_CHROMIUM=1)"
    );
    eprintln!("skipping the page check: chromium not found");
    false
}

fn page(args: &[&str]) -> serde_json::Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/serve_page.py");
    let out = Command::new("python3")
        .arg(script)
        .arg(bin("defo-train"))
        .arg(model())
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "serve_page.py {args:?}: {}{}",
        text(&out.stdout),
        text(&out.stderr)
    );
    serde_json::from_str(text(&out.stdout).lines().next().unwrap()).unwrap()
}

/// The projection along z of {φ < 0} at time node `t`, one flag per pixel of a `w` × `h`
/// front view that maps the grid's x/y box onto the picture (y up).
fn silhouette(g: &Grid4, t: usize, w: usize, h: usize) -> Vec<bool> {
    let (o, s, n) = (g.origin(), g.spacing(), g.dims());
    let ext = |a: usize| (n[a] - 1) as f64 * s[a];
    let steps = 8 * n[2];
    let mut out = vec![false; w * h];
    for py in 0..h {
        for px in 0..w {
            let x = o[0] + (px as f64 + 0.5) / w as f64 * ext(0);
            let y = o[1] + (1.0 - (py as f64 + 0.5) / h as f64) * ext(1);
            out[py * w + px] = (0..=steps).any(|k| {
                let z = o[2] + k as f64 / steps as f64 * ext(2);
                g.sample([x, y, z, o[3] + t as f64 * s[3]]) < 0.0
            });
        }
    }
    out
}

/// Pixels drawn (anything but the page's background colour).
fn drawn(png_path: &Path) -> (Vec<bool>, usize, usize) {
    let dec = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(png_path).unwrap(),
    ));
    let mut r = dec.read_info().unwrap();
    let mut buf = vec![0; r.output_buffer_size()];
    let info = r.next_frame(&mut buf).unwrap();
    let ch = info.line_size / info.width as usize;
    let bg = [29i32, 33, 38];
    let mask = buf[..info.buffer_size()]
        .chunks(ch)
        .map(|p| (0..3).map(|c| (p[c] as i32 - bg[c]).abs()).sum::<i32>() > 24)
        .collect();
    (mask, info.width as usize, info.height as usize)
}

/// Pixels where `a` and `b` differ that are more than `r` pixels from any pixel where `b`
/// changes (its silhouette's edge).
fn far_mismatches(a: &[bool], b: &[bool], w: usize, h: usize, r: usize) -> usize {
    let edge = |x: usize, y: usize| {
        let v = b[y * w + x];
        (x > 0 && b[y * w + x - 1] != v) || (y > 0 && b[(y - 1) * w + x] != v)
    };
    let mut near = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            if edge(x, y) {
                for yy in y.saturating_sub(r)..(y + r + 1).min(h) {
                    for xx in x.saturating_sub(r)..(x + r + 1).min(w) {
                        near[yy * w + xx] = true;
                    }
                }
            }
        }
    }
    (0..w * h).filter(|&i| a[i] != b[i] && !near[i]).count()
}

#[test]
fn the_page_loads_without_errors_and_draws_the_zero_sets_of_two_alpha() {
    if !chromium() {
        return;
    }
    let r = page(&["load"]);
    assert_eq!(r["kind"], "loaded");
    let d = workdir("serve-shots");
    let (w, h, t) = (160usize, 160usize, 2usize);
    let mut masks = Vec::new();
    // the page's mesh (default) for both α, its ray marcher for the first again
    for (k, (alpha, render)) in [("0.1,0.9", "mesh"), ("0.9,0.1", "mesh"), ("0.1,0.9", "ray")]
        .into_iter()
        .enumerate()
    {
        let png = d.join(format!("shot{k}.png"));
        let size = format!("{w}x{h}");
        let q = format!("render={render}");
        page(&[
            "shot",
            png.to_str().unwrap(),
            alpha,
            &t.to_string(),
            &size,
            &q,
        ]);
        let want = silhouette(&generated(&d, alpha), t, w, h);
        let (got, gw, gh) = drawn(&png);
        assert_eq!((gw, gh), (w, h));
        let inside = want.iter().filter(|&&b| b).count();
        assert!(
            inside > w * h / 10,
            "a drop and a basin show: {inside} pixels"
        );
        // the drawn silhouette is the SDF's within 2 pixels
        let far = far_mismatches(&got, &want, w, h, 2);
        assert!(
            far <= w * h / 500,
            "α {alpha}, {render}: {far} pixels differ farther than 2 px from the edge"
        );
        masks.push((got, want));
    }
    // the two α differ visibly, and the pictures differ where their zero sets do
    let diff_want = (0..w * h)
        .filter(|&i| masks[0].1[i] != masks[1].1[i])
        .count();
    let diff_got = (0..w * h)
        .filter(|&i| masks[0].1[i] != masks[1].1[i] && masks[0].0[i] != masks[1].0[i])
        .count();
    assert!(diff_want > w * h / 50, "the zero sets differ: {diff_want}");
    assert!(
        diff_got as f64 > 0.9 * diff_want as f64,
        "{diff_got} of {diff_want}"
    );
}

/// A slider dragged with real mouse events (Chromium's DevTools protocol): the page draws new
/// surfaces while the mouse is still moving (it used to draw none until the drag stopped, dropping
/// every answer whose α the slider had left), every picture shows an α the slider had, and the
/// last one the α where the drag ended.
#[test]
fn a_dragged_slider_updates_the_surface_during_the_drag() {
    if !chromium() {
        return;
    }
    let r = page(&["drag", "3"]);
    assert_eq!(r["kind"], "drag");
    let events = r["input_events"].as_u64().unwrap();
    let pictures = r["pictures_during_drag"].as_u64().unwrap();
    assert!(events >= 10, "the mouse moved the slider: {r}");
    // one picture per answer: a few per second even on a loaded machine (16 measured here)
    assert!(pictures >= 3, "pictures during a 3 s drag: {r}");
    assert_eq!(r["stale_pictures"], 0, "{r}");
    // answers that arrive after the slider moved on are drawn (the old page dropped every one:
    // with mouse moves faster than a request, it drew nothing until the drag stopped)
    assert!(
        r["drawn_after_slider_moved"].as_u64().unwrap() >= 1,
        "no answer drawn once the slider had moved: {r}"
    );
    assert_eq!(r["final_alpha_shown"], true, "{r}");
}

/// `defo-train pack`: ψ0 and the deformations as int16 in compressed archives; the packed model
/// generates what the original does within the quantisation errors it reports, from grid files
/// a third of the size or less.
#[test]
fn a_packed_model_generates_what_the_original_does() {
    let d = workdir("serve-pack");
    let m = model().to_str().unwrap();
    let s = ok_json(&run_tool(
        "defo-train",
        &d,
        &["pack", "--model", m, "-o", "packed", "--json", "-q"],
    ));
    let errs: f64 = s["grids"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| g["max_error"].as_f64().unwrap())
        .sum();
    assert!(
        errs > 0.0 && s["bytes_after"].as_u64() < s["bytes_before"].as_u64(),
        "{s}"
    );
    let size = |p: &Path| std::fs::metadata(p).unwrap().len();
    for f in ["psi0.npz", "ustar_1.npz"] {
        assert!(
            3 * size(&d.join("packed").join(f)) <= size(&model().join(f)),
            "{f}"
        );
    }
    let gen = |model: &str, out: &str| {
        ok_json(&run_tool(
            "defo-train",
            &d,
            &[
                "generate",
                "--model",
                model,
                "--alpha",
                "0.25,0.75",
                "-o",
                out,
                "-q",
            ],
        ));
        read_grid(&d.join(out))
            .unwrap()
            .grid
            .as_dim::<4>()
            .unwrap()
            .clone()
    };
    let (a, b) = (gen(m, "a.npz"), gen("packed", "b.npz"));
    let worst = a
        .data()
        .iter()
        .zip(b.data())
        .fold(0.0f64, |w, (x, y)| w.max(f64::from((x - y).abs())));
    // the SDF's gradient is at most ~1: a deformation error moves values by about as much
    assert!(worst <= 2.0 * errs + 1e-6, "{worst} vs errors {errs}");
    assert!(
        worst <= s["generated_max_diff"].as_f64().unwrap() * 10.0 + 1e-6,
        "{s}"
    );
}

/// The shipped 4D drop model (`--model drop-4d`, make paper-a-4d's, packed): at α = 0 it
/// generates its own ψ0 (the simulation at α = 0) back, at the centre α a space-time SDF whose
/// liquid volume holds over time, and `serve` serves it by name.
#[test]
fn the_shipped_drop_model_generates_and_serves_by_name() {
    let d = workdir("serve-shipped");
    let g = |alpha: &str, out: &str| {
        ok_json(&run_tool(
            "defo-train",
            &d,
            &[
                "generate", "--model", "drop-4d", "--alpha", alpha, "-o", out, "-q",
            ],
        ));
    };
    g("0,0,0", "zero.npz");
    let psi0 = liquid::io::resolve_model(Path::new("drop-4d")).join("psi0.npz");
    let e = ok_json(&run_tool(
        "eval-metrics",
        &d,
        &["sdf", "zero.npz", psi0.to_str().unwrap(), "--json"],
    ));
    let iou = e["iou"].as_f64().unwrap_or_else(|| panic!("{e}"));
    assert!(iou > 0.95, "IoU {iou} with psi0: {e}");
    g("0.5,0.5,0.5", "mid.npz");
    let mid = read_grid(&d.join("mid.npz")).unwrap();
    let mid = mid.grid.as_dim::<4>().unwrap();
    let [nx, ny, nz, nt] = mid.dims();
    let vol: Vec<f64> = (0..nt)
        .map(|t| {
            let s = &mid.data()[t * nx * ny * nz..(t + 1) * nx * ny * nz];
            s.iter().filter(|v| **v < 0.0).count() as f64
        })
        .collect();
    let mean = vol.iter().sum::<f64>() / nt as f64;
    assert!(mean > 0.05 * (nx * ny * nz) as f64, "some liquid: {vol:?}");
    assert!(
        vol.iter().all(|v| (v / mean - 1.0).abs() < 0.05),
        "volume over time: {vol:?}"
    );
    let srv = Server::start_model(std::ffi::OsStr::new("drop-4d"), &[]);
    let (st, info) = srv.request("GET", "/model");
    assert_eq!(st, 200);
    let info: serde_json::Value = serde_json::from_slice(&info).unwrap();
    assert_eq!(info["n_params"], 3);
    assert_eq!(info["dims"], serde_json::json!([41, 41, 41, 40]));
    assert_eq!(info["parameters"]["params"][2]["name"], "drop_size");
    let (st, body) = srv.request("GET", "/sdf?alpha=0.5%2C0.5%2C0.5&client=t");
    assert_eq!((st, body.len()), (200, WIRE_HEADER + nx * ny * nz * nt));
}
