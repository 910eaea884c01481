//! `defo-train serve`: paper A's interactive exploration as a local page in the browser.
//!
//! One HTTP server ([`crate::http`]: bounded sizes, loopback hosts only) and one generation thread that owns the
//! model. The page (`assets/serve/`, embedded in the binary) asks for `/sdf?alpha=…&client=C`;
//! a request of client C that is still queued when C asks again is answered 409 (superseded),
//! so a dragged slider never waits for the α it has already left. The SDF goes over the wire
//! as a truncated, u8-quantised grid (docs/FORMATS.md, "defo-train serve wire format").

use super::run::RunError;
use super::train::{Model, ModelJson, MODEL_JSON};
use crate::grid::Grid;
use crate::http;
use crate::io::{self, grid::read_grid};
use crate::sph::sweep::SweepInfo;
use rayon::prelude::*;
use std::collections::{HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::{mpsc, Arc, Condvar, Mutex};

/// The page, its script and its style, embedded.
const PAGE: &str = include_str!("../../assets/serve/index.html");
const SCRIPT: &str = include_str!("../../assets/serve/app.js");
/// The tab's icon: a drop.
const FAVICON: &str = "<svg xmlns='http://www.w3.org/2000/svg' viewBox='0 0 16 16'><path d='M8 1C6 5 3 7.5 3 10.5a5 5 0 0 0 10 0C13 7.5 10 5 8 1z' fill='#3a8ee6'/></svg>";

/// First bytes of every SDF message.
pub const WIRE_MAGIC: &[u8; 4] = b"LQSD";
/// Wire format version.
pub const WIRE_VERSION: u32 = 1;
/// Header bytes before the values.
pub const WIRE_HEADER: usize = 64;
/// Half-width of the transmitted band in cells of the first axis: φ is clamped to ±BAND_CELLS
/// cells and quantised to 255 steps (0.03 cells each).
pub const BAND_CELLS: f64 = 4.0;
/// Largest `/report` body accepted (a screenshot as a data URL fits).
const MAX_REPORT: u64 = 16 << 20;

/// Where the server listens.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    pub bind: String,
    pub port: u16,
    /// Connections served at once (generation is one at a time).
    pub connections: usize,
}

/// How a grid of the model is laid out for the page: spatial dimension (2 or 3) and the
/// number of time nodes (1 for a static grid), dims/origin/spacing padded to x, y, z, t.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Layout {
    pub space: usize,
    pub dims: [usize; 4],
    pub origin: [f64; 4],
    pub spacing: [f64; 4],
    /// φ ↔ byte: b = clamp(round(127.5 + 127.5·φ/band)), band in world units.
    pub band: f64,
}

impl Layout {
    /// The layout of grids like `g`; `time_axis`: the last axis is time (always for 4D).
    pub fn of<const D: usize>(g: &Grid<D>, time_axis: bool) -> Layout {
        let timed = D == 4 || time_axis;
        let space = if timed { D - 1 } else { D };
        let mut dims = [1; 4];
        let mut origin = [0.0; 4];
        let mut spacing = [1.0; 4];
        for a in 0..D {
            let slot = if timed && a == D - 1 { 3 } else { a };
            dims[slot] = g.dims()[a];
            origin[slot] = g.origin()[a];
            spacing[slot] = g.spacing()[a];
        }
        Layout {
            space,
            dims,
            origin,
            spacing,
            band: BAND_CELLS * g.spacing()[0],
        }
    }

    pub fn nodes(&self) -> usize {
        self.dims.iter().product()
    }

    /// The layout of time node `k` alone.
    pub fn time_node(&self, k: usize) -> Layout {
        let mut l = *self;
        l.dims[3] = 1;
        l.origin[3] = self.origin[3] + k as f64 * self.spacing[3];
        l
    }
}

/// One SDF as the page receives it: the 64-byte header, then one byte per node, x fastest and
/// time slowest (the grid's own order, so each time slice is one contiguous 3D texture).
pub fn encode(values: &[f32], l: &Layout) -> Vec<u8> {
    assert_eq!(values.len(), l.nodes(), "one value per node");
    let mut out = Vec::with_capacity(WIRE_HEADER + values.len());
    out.extend_from_slice(WIRE_MAGIC);
    out.extend_from_slice(&WIRE_VERSION.to_le_bytes());
    out.extend_from_slice(&(l.space as u32).to_le_bytes());
    for d in l.dims {
        out.extend_from_slice(&(d as u32).to_le_bytes());
    }
    for v in l.origin.iter().chain(&l.spacing) {
        out.extend_from_slice(&(*v as f32).to_le_bytes());
    }
    out.extend_from_slice(&(l.band as f32).to_le_bytes());
    debug_assert_eq!(out.len(), WIRE_HEADER);
    out.resize(WIRE_HEADER + values.len(), 0);
    let scale = (127.5 / l.band) as f32;
    out[WIRE_HEADER..]
        .par_chunks_mut(1 << 16)
        .zip(values.par_chunks(1 << 16))
        .for_each(|(o, v)| {
            for (b, &x) in o.iter_mut().zip(v) {
                // NaN maps to 0 (inside), never to an arbitrary byte
                *b = (127.5 + x * scale).round().clamp(0.0, 255.0) as u8;
            }
        });
    out
}

/// The value a byte stands for (the page's decoding), world units.
pub fn decode(b: u8, band: f64) -> f64 {
    (b as f64 - 127.5) / 127.5 * band
}

/// A sample of the model's data the page can overlay: its α and where its grid is.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Sample {
    pub index: usize,
    pub name: String,
    pub set: &'static str,
    pub alpha: Vec<f64>,
    #[serde(skip)]
    pub path: PathBuf,
}

/// What `/model` answers.
#[derive(Debug, Clone, serde::Serialize)]
struct Info {
    model: String,
    n_params: usize,
    space: usize,
    dims: [usize; 4],
    origin: [f64; 4],
    spacing: [f64; 4],
    band: f64,
    parameters: Option<SweepInfo>,
    /// What each parameter is, with its unit, where a built-in scene names it
    /// ("drop radius (m)"); null otherwise.
    param_docs: Vec<Option<&'static str>>,
    /// The tank generated liquid stays in (model.json's `tank`), drawn by the page.
    tank: Option<super::train::Tank>,
    samples: Vec<Sample>,
}

/// Why a generation request got no SDF.
#[derive(Debug)]
enum JobError {
    /// The same client asked for another α before this one started.
    Superseded,
    Failed(String),
}

type Reply = Result<(Arc<Vec<u8>>, f64), JobError>;

/// What a request asks the generation thread for.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    /// The whole grid.
    Full,
    /// One time node, first: the picture the page shows while the rest follows.
    Slice(usize),
}

struct Job {
    alpha: Vec<f32>,
    client: Option<String>,
    kind: Kind,
    reply: mpsc::Sender<Reply>,
}

/// Requests waiting for the generation thread, oldest first.
#[derive(Default)]
struct Queue {
    jobs: Mutex<VecDeque<Job>>,
    ready: Condvar,
}

impl Queue {
    /// Queues `job`; a queued job of the same client is answered Superseded.
    fn submit(&self, job: Job) {
        let mut jobs = self.jobs.lock().expect("queue lock");
        if let Some(c) = &job.client {
            jobs.retain(|j| {
                let stale = j.client.as_ref() == Some(c);
                if stale {
                    let _ = j.reply.send(Err(JobError::Superseded));
                }
                !stale
            });
        }
        jobs.push_back(job);
        self.ready.notify_one();
    }

    fn next(&self) -> Job {
        let mut jobs = self.jobs.lock().expect("queue lock");
        loop {
            if let Some(j) = jobs.pop_front() {
                return j;
            }
            jobs = self.ready.wait(jobs).expect("queue lock");
        }
    }
}

/// The state the handler threads share.
struct State {
    info: Info,
    info_json: String,
    layout: Layout,
    psi0: PathBuf,
    queue: Queue,
    /// Encoded reference grids (`/sample`, `/psi0`), read once.
    cache: Mutex<HashMap<Option<usize>, Arc<Vec<u8>>>>,
}

/// Loads the model, binds, calls `ready` with the page's URL and serves until the process
/// ends. Errors before `ready` (a model that does not load, an address in use) are returned.
pub fn serve(dir: &Path, o: &ServeOptions, ready: impl FnOnce(&str)) -> Result<(), RunError> {
    let json: ModelJson = io::read_model_json(&dir.join(MODEL_JSON), "defo-train")?;
    match json.dim {
        2 => serve_dim::<2>(dir, json, o, ready),
        3 => serve_dim::<3>(dir, json, o, ready),
        _ => serve_dim::<4>(dir, json, o, ready),
    }
}

/// The model directory's name for the page (its last component; never an absolute path).
fn model_name(dir: &Path) -> String {
    let abs = std::path::absolute(dir).unwrap_or_else(|_| dir.to_path_buf());
    abs.file_name()
        .map_or_else(|| "model".to_string(), |n| n.to_string_lossy().into_owned())
}

/// The model's training and validation samples whose grids are still where model.json says.
fn samples(json: &ModelJson) -> Vec<Sample> {
    let data = Path::new(&json.data_dir);
    let named: Vec<(&String, &'static str)> = json
        .train
        .iter()
        .map(|n| (n, "train"))
        .chain(json.validation.iter().map(|n| (n, "validation")))
        .collect();
    let found: Vec<Option<Sample>> = named
        .par_iter()
        .map(|(name, set)| {
            let path = data.join(name);
            let alpha = io::grid::read_alpha(&path).ok()??;
            Some(Sample {
                index: 0,
                name: name.to_string(),
                set,
                alpha,
                path,
            })
        })
        .collect();
    let missing = found.iter().filter(|s| s.is_none()).count();
    if missing > 0 && missing == found.len() {
        // a model away from its training data (a shipped or copied one): nothing is wrong
        log::info!(
            "the model's training data ({}) is not here: the page offers no reference overlays",
            data.display()
        );
    } else if missing > 0 {
        log::warn!(
            "{} of the model's {} data grids are not in {} (the page offers no reference for them)",
            missing,
            found.len(),
            data.display()
        );
    }
    let mut list: Vec<Sample> = found.into_iter().flatten().collect();
    for (i, s) in list.iter_mut().enumerate() {
        s.index = i;
    }
    list
}

fn serve_dim<const D: usize>(
    dir: &Path,
    json: ModelJson,
    o: &ServeOptions,
    ready: impl FnOnce(&str),
) -> Result<(), RunError> {
    let mut model = Model::<D>::load(dir)?;
    let psi0 = dir.join(&json.psi0);
    let time_axis = read_grid(&psi0)?.time_axis;
    let layout = Layout::of(model.psi0(), time_axis);
    let info = Info {
        // the directory's own name: the page needs no more, and a page must not learn where
        // on the disk the model lives
        model: model_name(dir),
        n_params: json.net.n,
        space: layout.space,
        dims: layout.dims,
        origin: layout.origin,
        spacing: layout.spacing,
        band: layout.band,
        parameters: json.parameters.clone(),
        param_docs: json.parameters.as_ref().map_or_else(Vec::new, |p| {
            p.params
                .iter()
                .map(|a| crate::sph::scene::param_doc(&a.name))
                .collect()
        }),
        tank: json.tank.clone(),
        samples: samples(&json),
    };
    let state = Arc::new(State {
        info_json: serde_json::to_string(&info).expect("plain data"),
        info,
        layout,
        psi0,
        queue: Queue::default(),
        cache: Mutex::new(HashMap::new()),
    });
    let listener = std::net::TcpListener::bind((o.bind.as_str(), o.port)).map_err(|e| {
        let e = e.to_string();
        let why = e.split(" (os error").next().unwrap_or(&e);
        RunError::Usage(format!("cannot listen on {}:{}: {why}", o.bind, o.port))
    })?;
    let addr = listener
        .local_addr()
        .map_or_else(|_| format!("{}:{}", o.bind, o.port), |a| a.to_string());
    let limits = http::Limits {
        connections: o.connections.max(1),
        ..http::Limits::default()
    };
    {
        let state = state.clone();
        std::thread::spawn(move || {
            http::serve(listener, limits, max_body, move |rq| handle(rq, &state))
        });
    }
    ready(&format!("http://{addr}/"));
    // the generation thread: this one, owning the model
    let layout = state.layout;
    let timed = layout.dims[3] > 1;
    let per_node = layout.nodes() / layout.dims[3];
    // the last whole grid sent, and the α whose first time node `prepare` began
    let mut finished: Option<(Vec<f32>, Arc<Vec<u8>>)> = None;
    let mut begun: Option<Vec<f32>> = None;
    loop {
        let job = state.queue.next();
        let clock = std::time::Instant::now();
        let ms = |c: std::time::Instant| c.elapsed().as_secs_f64() * 1e3;
        let failed = |e: RunError| JobError::Failed(e.to_string());
        let reply = match job.kind {
            Kind::Full => match &finished {
                Some((a, bytes)) if *a == job.alpha => Ok((bytes.clone(), 0.0)),
                _ => {
                    // the rest of an α begun by its first node, else the whole method
                    let g = if begun.as_ref() == Some(&job.alpha) {
                        model.fill_time(0..layout.dims[3])
                    } else {
                        model.generate(&job.alpha)
                    };
                    begun = None;
                    g.map(|g| Arc::new(encode(g.data(), &layout)))
                        .map(|b| {
                            finished = Some((job.alpha.clone(), b.clone()));
                            (b, ms(clock))
                        })
                        .map_err(failed)
                }
            },
            Kind::Slice(k) => {
                begun = None;
                let r = model
                    .prepare(&job.alpha, timed)
                    .and_then(|_| model.fill_time(k..k + 1))
                    .map(|g| {
                        let values = &g.data()[k * per_node..(k + 1) * per_node];
                        (Arc::new(encode(values, &layout.time_node(k))), ms(clock))
                    })
                    .map_err(failed);
                if r.is_ok() {
                    begun = Some(job.alpha.clone());
                }
                r
            }
        };
        let _ = job.reply.send(reply);
    }
}

/// The value of `key` in a query string (percent-decoded).
fn query(q: &str, key: &str) -> Option<String> {
    q.split('&').find_map(|kv| {
        let (k, v) = kv.split_once('=').unwrap_or((kv, ""));
        (k == key).then(|| percent_decode(v))
    })
}

fn percent_decode(s: &str) -> String {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        let hex = |c: u8| (c as char).to_digit(16);
        match b[i] {
            b'%' => {
                match (
                    b.get(i + 1).and_then(|&c| hex(c)),
                    b.get(i + 2).and_then(|&c| hex(c)),
                ) {
                    (Some(h), Some(l)) => {
                        out.push((h * 16 + l) as u8);
                        i += 3;
                        continue;
                    }
                    _ => out.push(b'%'),
                }
            }
            b'+' => out.push(b' '),
            c => out.push(c),
        }
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// α from `/sdf?alpha=a,b,…`: every entry a number in [0, 1], one per parameter.
pub fn parse_alpha(text: Option<&str>, n: usize) -> Result<Vec<f32>, String> {
    let text = text.ok_or("missing alpha (e.g. /sdf?alpha=0.5,0.5)")?;
    let values: Vec<f64> = text
        .split(',')
        .map(|s| {
            s.trim()
                .parse::<f64>()
                .map_err(|_| format!("alpha entry '{s}' is not a number"))
        })
        .collect::<Result<_, _>>()?;
    super::train::check_alpha(&values, n)?;
    Ok(values.iter().map(|&a| a as f32).collect())
}

type Resp = http::Response;

fn text(status: u16, body: &str) -> Resp {
    Resp::text(status, body)
}

fn bytes(body: Vec<u8>, kind: &str) -> Resp {
    Resp::new(200, kind, body).with_header("Cache-Control", "no-store")
}

/// The largest body a request may carry: `/report` takes a screenshot, the rest none to speak
/// of.
fn max_body(method: &str, path: &str) -> usize {
    match (method, path) {
        ("POST", "/report") => MAX_REPORT as usize,
        _ => 4 << 10,
    }
}

/// Answers one request.
fn handle(rq: &http::Request, st: &State) -> Resp {
    let (path, q) = (rq.path.as_str(), rq.query.as_str());
    let get = rq.method == "GET" || rq.method == "HEAD";
    match (path, get) {
        ("/" | "/index.html", true) => bytes(PAGE.into(), "text/html; charset=utf-8"),
        ("/app.js", true) => bytes(SCRIPT.into(), "text/javascript; charset=utf-8"),
        ("/favicon.ico", true) => bytes(FAVICON.into(), "image/svg+xml"),
        ("/model", true) => bytes(st.info_json.clone().into_bytes(), "application/json"),
        ("/sdf", true) => sdf(st, q, Kind::Full),
        ("/slice", true) => match query(q, "t").map(|t| t.parse::<usize>()) {
            Some(Ok(k)) if k < st.layout.dims[3] => sdf(st, q, Kind::Slice(k)),
            _ => text(
                400,
                &format!(
                    "slice needs t=K, a time node 0..{} (and alpha)",
                    st.layout.dims[3] - 1
                ),
            ),
        },
        ("/sample", true) => match query(q, "index").map(|i| i.parse::<usize>()) {
            Some(Ok(i)) if i < st.info.samples.len() => reference(st, Some(i)),
            Some(Ok(i)) => text(
                404,
                &format!("no sample {i}: the model has {}", st.info.samples.len()),
            ),
            _ => text(400, "sample needs index=K (a non-negative integer)"),
        },
        ("/psi0", true) => reference(st, None),
        ("/report", false) if rq.method == "POST" => {
            // for scripts: the page's benchmark and check results, one line each
            let body = String::from_utf8_lossy(&rq.body);
            println!("{}", crate::cli::escape_controls(&body));
            text(204, "")
        }
        (_, true) => text(
            404,
            &format!("{}: no such page", crate::cli::escape_controls(path)),
        ),
        _ => text(
            405,
            &format!(
                "{} {}: not allowed",
                rq.method,
                crate::cli::escape_controls(path)
            ),
        ),
    }
}

fn sdf(st: &State, q: &str, kind: Kind) -> Resp {
    let alpha = match parse_alpha(query(q, "alpha").as_deref(), st.info.n_params) {
        Ok(a) => a,
        Err(m) => return text(400, &m),
    };
    let (tx, rx) = mpsc::channel();
    st.queue.submit(Job {
        alpha,
        client: query(q, "client").filter(|c| !c.is_empty()),
        kind,
        reply: tx,
    });
    match rx.recv() {
        Ok(Ok((body, ms))) => bytes(body.to_vec(), "application/octet-stream")
            .with_header("X-Generate-Ms", &format!("{ms:.2}")),
        Ok(Err(JobError::Superseded)) => text(409, "superseded by a newer request of this client"),
        Ok(Err(JobError::Failed(m))) => text(500, &m),
        Err(_) => text(503, "the generation thread has stopped"),
    }
}

/// A training/validation grid (`Some(i)`) or ψ0 (`None`), encoded once and kept.
fn reference(st: &State, which: Option<usize>) -> Resp {
    if let Some(b) = st.cache.lock().expect("cache lock").get(&which) {
        return bytes(b.to_vec(), "application/octet-stream");
    }
    let path = which.map_or(st.psi0.clone(), |i| st.info.samples[i].path.clone());
    let encoded = read_grid(&path).map_err(|e| e.to_string()).and_then(|f| {
        let g = f.grid;
        let values: Vec<f32> = crate::with_grid!(&g, x => x.data().to_vec());
        if values.len() != st.layout.nodes() {
            return Err(format!(
                "{}: {} nodes, the model's grids have {}",
                path.display(),
                values.len(),
                st.layout.nodes()
            ));
        }
        Ok(encode(&values, &st.layout))
    });
    match encoded {
        Ok(b) => {
            let b = Arc::new(b);
            st.cache
                .lock()
                .expect("cache lock")
                .insert(which, b.clone());
            bytes(b.to_vec(), "application/octet-stream")
        }
        Err(m) => text(500, &m),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_wire_format_round_trips_within_one_step_and_clamps_the_band() {
        let g = Grid::from_fn(
            [5, 4, 3, 2],
            [0.0, 1.0, 2.0, 0.5],
            [0.1, 0.1, 0.1, 0.25],
            |p| (p[0] - 0.2 + 0.05 * p[3]) as f32,
        )
        .unwrap();
        let l = Layout::of(&g, true);
        assert_eq!((l.space, l.dims), (3, [5, 4, 3, 2]));
        let b = encode(g.data(), &l);
        assert_eq!(&b[..4], WIRE_MAGIC);
        assert_eq!(b.len(), WIRE_HEADER + 120);
        let u32_at = |o: usize| u32::from_le_bytes(b[o..o + 4].try_into().unwrap());
        let f32_at = |o: usize| f32::from_le_bytes(b[o..o + 4].try_into().unwrap());
        assert_eq!((u32_at(4), u32_at(8)), (WIRE_VERSION, 3));
        assert_eq!(
            [u32_at(12), u32_at(16), u32_at(20), u32_at(24)],
            [5, 4, 3, 2]
        );
        assert_eq!((f32_at(40), f32_at(56), f32_at(60)), (0.5, 0.25, 0.4));
        let step = l.band / 127.5;
        for (k, &v) in g.data().iter().enumerate() {
            let back = decode(b[WIRE_HEADER + k], l.band);
            let want = (v as f64).clamp(-l.band, l.band);
            assert!(
                (back - want).abs() <= 0.5 * step + 1e-6,
                "node {k}: {v} -> {back}"
            );
        }
        // a 2D static grid: z and t are single nodes
        let g2 = Grid::from_fn([3, 2], [0.0; 2], [1.0; 2], |p| p[0] as f32).unwrap();
        let l2 = Layout::of(&g2, false);
        assert_eq!((l2.space, l2.dims), (2, [3, 2, 1, 1]));
        // 2D + t: the last axis goes to the time slot
        let g3 = Grid::from_fn([3, 2, 4], [0.0; 3], [1.0, 1.0, 0.5], |p| p[0] as f32).unwrap();
        let l3 = Layout::of(&g3, true);
        assert_eq!((l3.space, l3.dims, l3.spacing[3]), (2, [3, 2, 1, 4], 0.5));
        assert_eq!(
            encode(&[f32::NAN, 1e30, -1e30], &l2.clone_with(3))[WIRE_HEADER..],
            [0, 255, 0]
        );
    }

    impl Layout {
        fn clone_with(&self, nx: usize) -> Layout {
            Layout {
                dims: [nx, 1, 1, 1],
                ..*self
            }
        }
    }

    #[test]
    fn alpha_is_parsed_strictly_and_queries_are_decoded() {
        assert_eq!(parse_alpha(Some("0.25,1"), 2), Ok(vec![0.25, 1.0]));
        for (bad, what) in [
            (None, "missing alpha"),
            (Some("0.5"), "1 entries, the model has 2"),
            (Some("0.5,x"), "'x' is not a number"),
            (Some("0.5,1.5"), "outside [0, 1]"),
            (Some("0.5,nan"), "outside [0, 1]"),
        ] {
            let e = parse_alpha(bad, 2).unwrap_err();
            assert!(e.contains(what), "{bad:?}: {e}");
        }
        assert_eq!(
            query("a=1&alpha=0.1%2C0.2", "alpha").as_deref(),
            Some("0.1,0.2")
        );
        assert_eq!(query("alpha", "alpha").as_deref(), Some(""));
        assert_eq!(query("x=%zz%4", "x").as_deref(), Some("%zz%4"));
        assert_eq!(query("x=1", "alpha"), None);
    }

    #[test]
    fn a_queued_request_of_the_same_client_is_superseded_others_are_kept() {
        let q = Queue::default();
        let job = |client: Option<&str>| {
            let (tx, rx) = mpsc::channel();
            let j = Job {
                alpha: vec![],
                client: client.map(str::to_string),
                kind: Kind::Full,
                reply: tx,
            };
            (j, rx)
        };
        let (a1, ra1) = job(Some("a"));
        let (b1, rb1) = job(Some("b"));
        let (n1, rn1) = job(None);
        let (a2, _ra2) = job(Some("a"));
        let (n2, _rn2) = job(None);
        for j in [a1, b1, n1, a2, n2] {
            q.submit(j);
        }
        assert!(matches!(ra1.try_recv(), Ok(Err(JobError::Superseded))));
        assert!(rb1.try_recv().is_err() && rn1.try_recv().is_err());
        let order: Vec<Option<String>> = (0..4).map(|_| q.next().client).collect();
        assert_eq!(
            order,
            [Some("b".into()), None, Some("a".into()), None],
            "oldest first"
        );
    }
}
