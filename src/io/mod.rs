//! File formats: the only module that touches the file system.
//!
//! - [`npy`]: NPY and NPZ arrays (float32, float64, int32, int64) with dtype and shape checks.
//! - [`frame`]: particle frames in NPZ, NPY (positions only), PLY and VTP, chosen by extension.
//! - [`ply`]: binary little-endian and ASCII PLY point clouds.
//! - [`vtk`]: XML PolyData (`.vtp`), XML ImageData (`.vti`) and `.pvd` time series for ParaView.
//! - [`grid`]: regular grids as NPZ (`values`, `origin`, `spacing`, optional `alpha`) and VTI.
//! - [`sequence`]: a directory of `frame_%05d.npz` plus `meta.json`.
//!
//! Every writer is atomic ([`AtomicFile`]): data goes to a hidden temporary file in the target
//! directory and is renamed onto the final name only once complete, so a failure never leaves a
//! half-written file under the final name.
//!
//! The path `-` is standard input for a reader of one file (read whole, its type told by its
//! first bytes) and standard output for a writer of one file (buffered and written on commit, so
//! a failure writes nothing; NPZ unless the writer's format is fixed).

pub mod frame;
pub mod grid;
pub mod import;
pub mod npy;
pub mod outputs;
pub mod patches;
pub mod ply;
pub mod sequence;
pub mod vdb;
pub mod vtk;
pub mod vtkxml;

use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// Everything that can go wrong reading or writing a file. Every message starts with the path.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    /// The file or directory could not be opened, created or read.
    /// (The OS error is part of the message, not a `source`, so that `{:#}` prints it once.)
    #[error("{}: {}", path.display(), describe_os_error(error))]
    Os {
        path: PathBuf,
        error: std::io::Error,
    },
    /// The file exists but its content is not what the format requires.
    #[error("{}: {msg}", path.display())]
    Format { path: PathBuf, msg: String },
    /// A named array is missing from an NPZ file.
    #[error("{}: no array '{name}' (the file has: {})", path.display(), list_or_none(found))]
    MissingArray {
        path: PathBuf,
        name: String,
        found: Vec<String>,
    },
    /// An array has the wrong dtype.
    #[error("{}: {}has dtype {found}, expected {expected}", path.display(), label(name))]
    Dtype {
        path: PathBuf,
        name: String,
        found: String,
        expected: String,
    },
    /// An array has the wrong shape.
    #[error("{}: {}has shape {found:?}, expected {expected}", path.display(), label(name))]
    Shape {
        path: PathBuf,
        name: String,
        found: Vec<usize>,
        expected: String,
    },
    /// An array holds NaN or infinity where finite numbers are required.
    #[error("{}: {}has a non-finite value ({value}) at flat index {index}", path.display(), label(name))]
    NonFinite {
        path: PathBuf,
        name: String,
        index: usize,
        value: f64,
    },
}

/// "array 'pos' " for a named array, "array " for the single array of an NPY file.
fn label(name: &str) -> String {
    if name.is_empty() {
        "array ".to_string()
    } else {
        format!("array '{name}' ")
    }
}

fn list_or_none(names: &[String]) -> String {
    if names.is_empty() {
        "no arrays".to_string()
    } else {
        names.join(", ")
    }
}

/// `std::io::Error`'s Display adds "(os error 2)"; keep the words only.
fn describe_os_error(e: &std::io::Error) -> String {
    match e.kind() {
        std::io::ErrorKind::NotFound => "no such file or directory".to_string(),
        std::io::ErrorKind::PermissionDenied => "permission denied".to_string(),
        std::io::ErrorKind::UnexpectedEof => "file is truncated (unexpected end of file)".into(),
        std::io::ErrorKind::StorageFull => "no space left on device".to_string(),
        std::io::ErrorKind::QuotaExceeded => "disk quota exceeded".to_string(),
        _ => {
            let s = e.to_string();
            match s.find(" (os error") {
                Some(i) => s[..i].to_string(),
                None => s,
            }
        }
    }
}

impl IoError {
    pub(crate) fn os(path: &Path, source: std::io::Error) -> Self {
        IoError::Os {
            path: path.to_path_buf(),
            error: source,
        }
    }
    pub(crate) fn format(path: &Path, msg: impl Into<String>) -> Self {
        // messages from parsers may span lines; errors are printed on one line
        let msg: String = msg.into();
        let msg = msg.split_whitespace().collect::<Vec<_>>().join(" ");
        IoError::Format {
            path: path.to_path_buf(),
            msg,
        }
    }
}

pub type Result<T, E = IoError> = std::result::Result<T, E>;

/// Whether a path names standard input or output (`-`).
pub fn is_stdio(path: &Path) -> bool {
    path.as_os_str() == "-"
}

/// Standard input, read whole on first use (one reader per process can have it).
pub(crate) fn stdin_bytes() -> Result<&'static [u8]> {
    static DATA: std::sync::OnceLock<std::result::Result<Vec<u8>, String>> =
        std::sync::OnceLock::new();
    let data = DATA.get_or_init(|| {
        let mut v = Vec::new();
        std::io::Read::read_to_end(&mut std::io::stdin().lock(), &mut v)
            .map(|_| v)
            .map_err(|e| describe_os_error(&e))
    });
    match data {
        Ok(v) if v.is_empty() => Err(IoError::format(Path::new("-"), "standard input is empty")),
        Ok(v) => Ok(v),
        Err(e) => Err(IoError::format(
            Path::new("-"),
            format!("cannot read standard input: {e}"),
        )),
    }
}

/// The type of an input file: its extension, or for `-` what its first bytes say (`npz`,
/// `npy`, `ply`, `json`; empty when unknown).
pub(crate) fn input_kind(path: &Path) -> Result<String> {
    if !is_stdio(path) {
        return Ok(extension(path));
    }
    let b = stdin_bytes()?;
    let kind = if b.starts_with(b"PK\x03\x04") || b.starts_with(b"PK\x05\x06") {
        "npz"
    } else if b.starts_with(b"\x93NUMPY") {
        "npy"
    } else if b.starts_with(b"ply") {
        "ply"
    } else if b.trim_ascii_start().starts_with(b"{") {
        "json"
    } else {
        ""
    };
    Ok(kind.to_string())
}

/// Where an [`AtomicFile`] goes until commit.
enum Sink {
    File(BufWriter<File>),
    /// Standard output, buffered whole (NPZ writers seek).
    Stdout(std::io::Cursor<Vec<u8>>),
}

impl Write for Sink {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        match self {
            Sink::File(f) => f.write(buf),
            Sink::Stdout(c) => c.write(buf),
        }
    }
    fn flush(&mut self) -> std::io::Result<()> {
        match self {
            Sink::File(f) => f.flush(),
            Sink::Stdout(_) => Ok(()),
        }
    }
}

impl Seek for Sink {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        match self {
            Sink::File(f) => f.seek(pos),
            Sink::Stdout(c) => c.seek(pos),
        }
    }
}

/// A file being written under a temporary name; [`AtomicFile::commit`] renames it onto the final
/// path. Dropping it without commit deletes the temporary file. The target `-` is standard
/// output, written on commit.
pub struct AtomicFile {
    target: PathBuf,
    tmp: PathBuf,
    writer: Option<Sink>,
    /// The first write error: later writes are discarded (so that a writer dropped after an
    /// error, such as a zip archive finalising itself, neither fails again nor prints), and
    /// commit returns it.
    failed: Option<std::io::Error>,
    /// The stream position and length as the writer sees them, kept also after a failure (a
    /// zip archive finalising itself seeks back to patch its headers: it must see the
    /// positions it expects, or it fails again and prints).
    pos: u64,
    len: u64,
}

/// A file written whole but not yet renamed onto its name, while an [`OutputGroup`] is open.
enum Pending {
    Rename { tmp: PathBuf, target: PathBuf },
    Stdout { bytes: Vec<u8>, target: PathBuf },
}

/// The pending files of the open [`OutputGroup`] (`None`: no group, commits are immediate).
static GROUP: std::sync::Mutex<Option<Vec<Pending>>> = std::sync::Mutex::new(None);

fn group() -> std::sync::MutexGuard<'static, Option<Vec<Pending>>> {
    GROUP.lock().unwrap_or_else(|p| p.into_inner())
}

/// All or nothing for the files of one command: while a group is open, [`AtomicFile::commit`]
/// completes each file under its temporary name and defers the rename; [`OutputGroup::commit`]
/// renames them all, and dropping the group without commit (an error on the way) deletes them.
/// So a command that writes a grid, its `.vti` and a mesh and fails on the mesh (a full disk)
/// leaves none of the three, and an earlier run's files as they were. Commands that keep their
/// progress by design (`sph-sim`'s frames, training checkpoints) do not open one. Groups do not
/// nest: a group opened inside another is inert and the outer one decides.
pub struct OutputGroup {
    active: bool,
}

impl OutputGroup {
    pub fn begin() -> OutputGroup {
        let mut g = group();
        if g.is_some() {
            return OutputGroup { active: false };
        }
        *g = Some(Vec::new());
        OutputGroup { active: true }
    }

    /// Publishes every file of the group, in the order they were completed.
    pub fn commit(mut self) -> Result<()> {
        if !self.active {
            return Ok(());
        }
        self.active = false;
        let pending = group().take().unwrap_or_default();
        let mut it = pending.into_iter();
        while let Some(p) = it.next() {
            if let Err(e) = publish(p) {
                it.for_each(discard);
                return Err(e);
            }
        }
        Ok(())
    }
}

impl Drop for OutputGroup {
    fn drop(&mut self) {
        if self.active {
            group()
                .take()
                .unwrap_or_default()
                .into_iter()
                .for_each(discard);
        }
    }
}

/// Publishes now the pending files of the open group that lie under `dir` (a staging directory
/// about to be moved into place: its files must have their names first).
pub(crate) fn publish_pending_under(dir: &Path) -> Result<()> {
    let mine: Vec<Pending> = {
        let mut g = group();
        let Some(list) = g.as_mut() else {
            return Ok(());
        };
        let (mine, rest) = std::mem::take(list).into_iter().partition(|p| match p {
            Pending::Rename { target, .. } => target.starts_with(dir),
            Pending::Stdout { .. } => false,
        });
        *list = rest;
        mine
    };
    mine.into_iter().try_for_each(publish)
}

fn publish(p: Pending) -> Result<()> {
    match p {
        Pending::Rename { tmp, target } => std::fs::rename(&tmp, &target).map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            IoError::os(&target, e)
        }),
        Pending::Stdout { bytes, target } => {
            let mut out = std::io::stdout().lock();
            out.write_all(&bytes)
                .and_then(|_| out.flush())
                .map_err(|e| IoError::os(&target, e))
        }
    }
}

fn discard(p: Pending) {
    if let Pending::Rename { tmp, .. } = p {
        let _ = std::fs::remove_file(tmp);
    }
}

impl AtomicFile {
    /// Creates the temporary file beside `target`. The parent directory must exist.
    pub fn create(target: &Path) -> Result<Self> {
        if is_stdio(target) {
            return Ok(AtomicFile {
                target: target.to_path_buf(),
                tmp: PathBuf::new(),
                writer: Some(Sink::Stdout(std::io::Cursor::new(Vec::new()))),
                failed: None,
                pos: 0,
                len: 0,
            });
        }
        // side outputs named after `-o -` (`-.vti`, `-_surface.vtp`) have no real name
        if target.file_name().is_some_and(|n| {
            n.to_string_lossy().starts_with("-.") || n.to_string_lossy().starts_with("-_")
        }) {
            return Err(IoError::format(
                target,
                "a side output (--vtk, --mesh, ...) of an output written to standard output \
                 has no name: give -o a file name to write it",
            ));
        }
        let dir = match target.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => PathBuf::from("."),
        };
        if !dir.is_dir() {
            return Err(IoError::format(
                target,
                format!("cannot write: directory {} does not exist", dir.display()),
            ));
        }
        if target.is_dir() {
            return Err(IoError::format(
                target,
                "is a directory (the output here is a file)",
            ));
        }
        let name = target
            .file_name()
            .ok_or_else(|| IoError::format(target, "not a file name"))?
            .to_string_lossy()
            .into_owned();
        // unique per file written: a file rewritten while an OutputGroup defers its renames
        // (frames.pvd after every frame) has one pending temporary per version
        static SERIAL: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let k = SERIAL.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let tmp = dir.join(format!(".{name}.{}.{k}.tmp", std::process::id()));
        // errors name the output, not the hidden temporary file
        let file = File::create(&tmp).map_err(|e| {
            IoError::format(
                target,
                format!(
                    "cannot write in {}: {}",
                    dir.display(),
                    describe_os_error(&e)
                ),
            )
        })?;
        Ok(AtomicFile {
            target: target.to_path_buf(),
            tmp,
            writer: Some(Sink::File(BufWriter::with_capacity(1 << 20, file))),
            failed: None,
            pos: 0,
            len: 0,
        })
    }

    /// The final path this file will have.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Flushes and renames the temporary file onto the target (or, while an [`OutputGroup`] is
    /// open, leaves the rename to the group). Atomic against a failing or killed process; not
    /// fsynced (durability across power loss is not a goal: it would cost more than the write
    /// itself on long sequences).
    pub fn commit(mut self) -> Result<()> {
        let sink = self.writer.take().expect("writer present until commit");
        if let Some(e) = self.failed.take() {
            if matches!(sink, Sink::File(_)) {
                drop(sink);
                let _ = std::fs::remove_file(&self.tmp);
            }
            return Err(IoError::os(&self.target, e));
        }
        let writer = match sink {
            Sink::File(f) => f,
            Sink::Stdout(c) => {
                let p = Pending::Stdout {
                    bytes: c.into_inner(),
                    target: self.target.clone(),
                };
                return match group().as_mut() {
                    Some(list) => {
                        list.push(p);
                        Ok(())
                    }
                    None => publish(p),
                };
            }
        };
        let file = writer.into_inner().map_err(|e| {
            let _ = std::fs::remove_file(&self.tmp);
            IoError::os(&self.target, e.into_error())
        })?;
        drop(file);
        let p = Pending::Rename {
            tmp: std::mem::take(&mut self.tmp),
            target: self.target.clone(),
        };
        match group().as_mut() {
            Some(list) => {
                // a newer version of a pending file replaces the older one
                if let Some(i) = list.iter().position(
                    |q| matches!(q, Pending::Rename { target, .. } if *target == self.target),
                ) {
                    discard(list.remove(i));
                }
                list.push(p);
                Ok(())
            }
            None => publish(p),
        }
    }

    fn writer(&mut self) -> &mut Sink {
        self.writer.as_mut().expect("writer present until commit")
    }

    /// Runs one operation on the sink unless an earlier one failed (then it is discarded and
    /// `ok` returned); the first error is kept for commit.
    fn guarded<T>(
        &mut self,
        ok: T,
        op: impl FnOnce(&mut Sink) -> std::io::Result<T>,
    ) -> std::io::Result<T> {
        if self.failed.is_some() {
            return Ok(ok);
        }
        op(self.writer()).inspect_err(|e| {
            self.failed = Some(std::io::Error::new(e.kind(), e.to_string()));
        })
    }

    fn advance(&mut self, k: usize) {
        self.pos += k as u64;
        self.len = self.len.max(self.pos);
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let k = self.guarded(buf.len(), |w| w.write(buf))?;
        self.advance(k);
        Ok(k)
    }
    fn write_all(&mut self, buf: &[u8]) -> std::io::Result<()> {
        self.guarded((), |w| w.write_all(buf))?;
        self.advance(buf.len());
        Ok(())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.guarded((), |w| w.flush())
    }
}

impl Seek for AtomicFile {
    fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
        // after a failure, where the writer would be (its writes are discarded)
        let virtual_pos = match to {
            SeekFrom::Start(p) => Some(p),
            SeekFrom::Current(d) => self.pos.checked_add_signed(d),
            SeekFrom::End(d) => self.len.checked_add_signed(d),
        };
        let p = self.guarded(virtual_pos.unwrap_or(0), |w| w.seek(to))?;
        self.pos = p;
        self.len = self.len.max(p);
        Ok(p)
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if let Some(w) = self.writer.take() {
            if matches!(w, Sink::File(_)) {
                let _ = std::fs::remove_file(&self.tmp);
            }
        }
    }
}

thread_local! {
    static QUIET_PANICS: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Runs a third-party reader that may panic on malformed input, turning a panic into `Err(())`
/// without the panic's message on stderr (errors are one line, ours). The process's panic hook
/// is wrapped once: it stays silent only on a thread inside this call, so a real bug elsewhere
/// still prints.
pub(crate) fn catch_quietly<T>(f: impl FnOnce() -> T) -> std::result::Result<T, ()> {
    static HOOK: std::sync::Once = std::sync::Once::new();
    HOOK.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !QUIET_PANICS.with(|q| q.get()) {
                previous(info)
            }
        }));
    });
    let was = QUIET_PANICS.with(|q| q.replace(true));
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
    QUIET_PANICS.with(|q| q.set(was));
    r.map_err(|_| ())
}

/// Writes a whole file atomically from a closure that fills the writer.
pub fn write_atomic<F>(target: &Path, fill: F) -> Result<()>
where
    F: FnOnce(&mut AtomicFile) -> std::io::Result<()>,
{
    let mut file = AtomicFile::create(target)?;
    fill(&mut file).map_err(|e| IoError::os(target, e))?;
    file.commit()
}

/// Creates a directory (and its parents) for outputs.
pub fn create_dir_all(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| IoError::os(dir, e))
}

/// The entries of a directory, sorted by name, that pass `keep`.
pub fn list_dir(dir: &Path, keep: impl Fn(&Path) -> bool) -> Result<Vec<PathBuf>> {
    let mut out: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| IoError::os(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| keep(p))
        .collect();
    out.sort();
    Ok(out)
}

/// The models shipped with the toolchain (`models/NAME/` in the repository; `make install`
/// puts them in `PREFIX/share/liquid-dl/models/`), which `--model NAME` finds.
pub const SHIPPED_MODELS: &[&str] = &["liquid-3d", "drop-4d"];

/// Where shipped models are looked for, in order: the directories of `$LIQUID_DL_MODELS`
/// (colon-separated), `share/liquid-dl/models` beside the executable's `bin/` (an install), and
/// the `models/` directory of the source tree the executable was built from.
pub fn model_search_path() -> Vec<PathBuf> {
    let mut dirs: Vec<PathBuf> = std::env::var_os("LIQUID_DL_MODELS")
        .map(|v| {
            std::env::split_paths(&v)
                .filter(|p| !p.as_os_str().is_empty())
                .collect()
        })
        .unwrap_or_default();
    if let Some(prefix) = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().and_then(Path::parent).map(Path::to_path_buf))
    {
        dirs.push(prefix.join("share/liquid-dl/models"));
    }
    dirs.push(Path::new(env!("CARGO_MANIFEST_DIR")).join("models"));
    dirs
}

/// Whether `arg` may name a shipped model: a bare name (no `/` or `.`).
fn is_model_name(arg: &Path) -> bool {
    let s = arg.to_string_lossy();
    !s.is_empty() && !s.contains(['/', '.'])
}

/// A `--model` argument as a model directory: an existing path as it is; otherwise a bare
/// name (no `/` or `.`) is looked up in [`model_search_path`] (a directory NAME holding
/// model.json). Anything not found is returned unchanged, for the reader to report
/// ([`read_model_json`] then names the shipped models).
pub fn resolve_model(arg: &Path) -> PathBuf {
    if arg.exists() || !is_model_name(arg) {
        return arg.to_path_buf();
    }
    model_search_path()
        .iter()
        .map(|d| d.join(arg))
        .find(|d| d.join("model.json").is_file())
        .unwrap_or_else(|| arg.to_path_buf())
}

/// The bytes of the regular files directly in `dir`.
pub fn dir_bytes(dir: &Path) -> Result<u64> {
    let files = list_dir(dir, |p| p.is_file())?;
    files.iter().try_fold(0u64, |n, f| {
        std::fs::metadata(f)
            .map(|m| n + m.len())
            .map_err(|e| IoError::os(f, e))
    })
}

/// Renames a file (used to publish a file written under a temporary name by another library).
pub fn rename(from: &Path, to: &Path) -> Result<()> {
    std::fs::rename(from, to).map_err(|e| IoError::os(to, e))
}

/// Writes a network's variables as safetensors, atomically (through a temporary name beside it).
pub fn save_weights(vm: &candle_nn::VarMap, path: &Path) -> Result<()> {
    let name = path
        .file_name()
        .map_or("weights".into(), |n| n.to_string_lossy());
    let tmp = path.with_file_name(format!(".{name}.tmp"));
    vm.save(&tmp)
        .map_err(|e| IoError::format(path, format!("cannot save the weights: {e}")))?;
    rename(&tmp, path)
}

/// Loads safetensors weights into the variables of `vm` (names and shapes must match).
pub fn load_weights(vm: &mut candle_nn::VarMap, path: &Path) -> Result<()> {
    vm.load(path)
        .map_err(|e| IoError::format(path, format!("cannot load the weights: {e}")))
}

/// Checks that a weights file can hold `at_least` f32 weights (4 bytes each) before a network
/// of that size is built from `json`'s description: a width typo (10^13) is an error naming
/// both files, not an allocation abort.
pub fn check_weights_size(weights: &Path, at_least: f64, json: &Path) -> Result<()> {
    let len = std::fs::metadata(weights)
        .map_err(|e| IoError::os(weights, e))?
        .len();
    if at_least.is_finite() && at_least * 4.0 <= len as f64 {
        return Ok(());
    }
    Err(IoError::format(
        json,
        format!(
            "its network has at least {at_least:.3e} weights, but {} holds at most {} ({len} bytes): a layer size in it is wrong",
            weights.display(),
            len / 4
        ),
    ))
}

/// The memory the kernel says is available to a new allocation (MemAvailable of
/// /proc/meminfo), None where it cannot tell.
pub fn available_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kib.checked_mul(1024)
}

/// Opens an input file for reading; a directory where a file is expected is an error saying
/// so (reading one gave "No such device" from the memory map, or "Is a directory").
pub fn open_file(path: &Path) -> Result<std::fs::File> {
    let file = std::fs::File::open(path).map_err(|e| IoError::os(path, e))?;
    if file.metadata().is_ok_and(|m| m.is_dir()) {
        return Err(IoError::format(path, "is a directory, not a file"));
    }
    Ok(file)
}

/// Reads a whole text file (JSON side files, sweep files).
pub fn read_to_string(path: &Path) -> Result<String> {
    let mut text = String::new();
    std::io::Read::read_to_string(&mut open_file(path)?, &mut text)
        .map_err(|e| IoError::os(path, e))?;
    Ok(text)
}

/// Writes a value as pretty JSON, atomically.
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(value)
        .map_err(|e| IoError::format(path, format!("cannot encode JSON: {e}")))?;
    write_atomic(path, |w| {
        w.write_all(text.as_bytes())?;
        w.write_all(b"\n")
    })
}

/// Reads a JSON file into a typed value; errors name the file, line and column.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = read_to_string(path)?;
    serde_json::from_str(&text).map_err(|e| IoError::format(path, format!("invalid JSON: {e}")))
}

/// Reads the `model.json` of a `tool` ("pc-upsample" or "defo-train") model directory, first
/// telling the two kinds apart so that the other tool's model is named as such rather than
/// reported as a missing field.
pub fn read_model_json<T: serde::de::DeserializeOwned>(path: &Path, tool: &str) -> Result<T> {
    if let Some(dir) = path.parent().filter(|d| !d.exists() && is_model_name(d)) {
        let looked: Vec<String> = model_search_path()
            .iter()
            .map(|d| d.display().to_string())
            .collect();
        return Err(IoError::format(
            path,
            format!(
                "no model directory '{}', and no shipped model of that name (shipped: {}; \
                 looked in {}; LIQUID_DL_MODELS adds directories)",
                dir.display(),
                SHIPPED_MODELS.join(", "),
                looked.join(", ")
            ),
        ));
    }
    let v: serde_json::Value = read_json(path)?;
    let kind = match v.get("format").and_then(|f| f.as_str()) {
        Some(f) => f.to_string(),
        None if v.get("psi0").is_some() && v.get("aligned").is_some() => "defo-train".into(),
        None => String::new(),
    };
    if !kind.is_empty() && kind != tool {
        let what = match kind.as_str() {
            "pc-upsample" => "a pc-upsample model (paper B's upsampling network)".to_string(),
            "defo-train" => "a defo-train model (paper A's deformation networks)".to_string(),
            k => format!("a '{k}' model"),
        };
        return Err(IoError::format(
            path,
            format!("{what}, not {tool}'s: give --model a directory that `{tool} fit` wrote"),
        ));
    }
    serde_json::from_value(v)
        .map_err(|e| IoError::format(path, format!("not a {tool} model.json ({e})")))
}

/// The lower-case extension of a path ("npz", "ply", …), or "" if none.
/// A path's lower-case extension; `-` (standard output) counts as `npz`.
pub(crate) fn extension(path: &Path) -> String {
    if is_stdio(path) {
        return "npz".into();
    }
    path.extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default()
}

/// Writes an RGB image as PNG, atomically.
pub fn write_png(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<()> {
    let mut f = AtomicFile::create(path)?;
    {
        let mut enc = png::Encoder::new(&mut f, width, height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc
            .write_header()
            .map_err(|e| IoError::format(path, format!("cannot write PNG: {e}")))?;
        w.write_image_data(rgb)
            .map_err(|e| IoError::format(path, format!("cannot write PNG: {e}")))?;
    }
    f.commit()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fresh, empty directory for one test of `io` or its submodules.
    pub(super) fn tmpdir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("liquid-io-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn atomic_file_leaves_nothing_on_failure() {
        let d = tmpdir("atomic");
        let target = d.join("out.bin");
        let r = write_atomic(&target, |w| {
            w.write_all(b"partial")?;
            Err(std::io::Error::other("simulated failure"))
        });
        assert!(r.is_err());
        assert!(!target.exists());
        assert_eq!(
            std::fs::read_dir(&d).unwrap().count(),
            0,
            "temporary file left behind"
        );
        write_atomic(&target, |w| w.write_all(b"complete")).unwrap();
        assert_eq!(std::fs::read(&target).unwrap(), b"complete");
        assert_eq!(std::fs::read_dir(&d).unwrap().count(), 1);
    }

    #[test]
    fn a_packed_grid_reads_back_within_its_quantisation_step() {
        use crate::grid::Grid;
        let d = tmpdir("packed");
        // a sphere's SDF over a 3D grid with two components (value, value²): smooth and signed
        let dims = [24, 20, 16];
        let mut v = Vec::new();
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    let x = [i as f64 * 0.05, j as f64 * 0.05, k as f64 * 0.05];
                    let r =
                        ((x[0] - 0.6).powi(2) + (x[1] - 0.5).powi(2) + (x[2] - 0.4).powi(2)).sqrt();
                    v.extend([(r - 0.3) as f32, ((r - 0.3) * (r - 0.3)) as f32]);
                }
            }
        }
        let g = Grid::<3>::from_vec(dims, [0.1, 0.2, 0.3], [0.05; 3], 2, v).unwrap();
        let (plain, packed) = (d.join("plain.npz"), d.join("packed.npz"));
        grid::write_grid(&plain, &g, Some(&[0.25])).unwrap();
        let err = grid::write_grid_packed(&packed, &g, Some(&[0.25]), false, None).unwrap();
        let top = g.data().iter().fold(0.0f32, |m, x| m.max(x.abs())) as f64;
        assert!(err > 0.0 && err <= 0.5 * top / 32767.0 * 1.0001, "{err}");
        let back = grid::read_grid(&packed).unwrap();
        assert_eq!(back.alpha, Some(vec![0.25]));
        let crate::grid::AnyGrid::D3(b) = back.grid else {
            panic!("3D")
        };
        assert_eq!((b.dims(), b.ncomp()), (dims, 2));
        assert_eq!((b.origin(), b.spacing()), (g.origin(), g.spacing()));
        let worst = b
            .data()
            .iter()
            .zip(g.data())
            .fold(0.0f64, |m, (x, y)| m.max(f64::from((x - y).abs())));
        assert!(worst <= err * 1.0001 + 1e-9, "{worst} > {err}");
        // a quarter of the float32 file or less
        let size = |p: &Path| std::fs::metadata(p).unwrap().len();
        assert!(
            4 * size(&packed) < size(&plain),
            "{} vs {}",
            size(&packed),
            size(&plain)
        );
        // a packed file whose scale is missing or not positive is refused, naming it
        let mut z = npy::NpzOut::create(&d.join("bad.npz"), true).unwrap();
        z.add(
            "values_q",
            &npy::AnyArray::I16(ndarray::ArrayD::zeros(ndarray::IxDyn(&[2, 2]))),
        )
        .unwrap();
        z.add_f64("values_scale", &ndarray::Array1::from(vec![-1.0]))
            .unwrap();
        z.add_f64("origin", &ndarray::Array1::from(vec![0.0, 0.0]))
            .unwrap();
        z.add_f64("spacing", &ndarray::Array1::from(vec![1.0, 1.0]))
            .unwrap();
        z.finish().unwrap();
        let msg = grid::read_grid(&d.join("bad.npz")).unwrap_err().to_string();
        assert!(
            msg.contains("bad.npz") && msg.contains("values_scale"),
            "{msg}"
        );
    }

    #[test]
    fn a_shipped_model_is_found_by_name_and_a_missing_one_named() {
        // the source tree's models/ is on the search path
        let m = resolve_model(Path::new("liquid-3d"));
        assert!(m.join("model.json").is_file(), "{}", m.display());
        // an existing path is kept as it is, one not found is left to its reader
        assert_eq!(resolve_model(Path::new("src")), Path::new("src"));
        assert_eq!(resolve_model(Path::new("no/such")), Path::new("no/such"));
        let missing = resolve_model(Path::new("no-such-model"));
        assert_eq!(missing, Path::new("no-such-model"));
        let e = read_model_json::<serde_json::Value>(&missing.join("model.json"), "pc-upsample")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("no-such-model/model.json: no model directory 'no-such-model'")
                && e.contains("liquid-3d, drop-4d"),
            "{e}"
        );
    }

    #[test]
    fn surface_of_a_4d_grid_is_one_mesh_per_time_node() {
        use crate::grid::{AnyGrid, Grid};
        let d = tmpdir("surface4d");
        // a sphere of radius 0.3 + 0.1·t, three time nodes
        let g = Grid::<4>::from_fn([12, 12, 12, 3], [-0.6; 4], [0.1; 4], |p| {
            let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            (r - 0.3 - 0.1 * (p[3] + 0.6)) as f32
        })
        .unwrap();
        let s = crate::sdf::mesh::surfaces(&AnyGrid::D4(g.clone()), true).unwrap();
        let pvd = grid::write_surface_vtk(&d.join("s"), &s).unwrap();
        assert_eq!(pvd, d.join("s_surface.pvd"));
        let entries = vtk::read_pvd(&pvd).unwrap();
        let times: Vec<f64> = entries.iter().map(|e| e.0).collect();
        assert_eq!(times.len(), 3);
        for (k, t) in times.iter().enumerate() {
            assert!((t - (-0.6 + 0.1 * k as f64)).abs() < 1e-9, "{times:?}");
        }
        // the surfaces grow with t: file sizes increase
        let sizes: Vec<u64> = entries
            .iter()
            .map(|e| std::fs::metadata(&e.1).unwrap().len())
            .collect();
        assert!(sizes[0] < sizes[1] && sizes[1] < sizes[2], "{sizes:?}");
        // a vector grid has no surface
        let u = Grid::<3>::zeros([4, 4, 4], [0.0; 3], [0.1; 3], 3).unwrap();
        let e = crate::sdf::mesh::surfaces(&AnyGrid::D3(u), false).unwrap_err();
        assert!(e.contains("scalar grid"), "{e}");
        assert!(!d.join("u_surface.vtp").exists());
    }

    #[test]
    fn a_directory_or_unwritable_folder_in_the_way_leaves_no_temporary_file() {
        let d = tmpdir("in-the-way");
        std::fs::create_dir_all(d.join("out.npz")).unwrap();
        let e = write_atomic(&d.join("out.npz"), |w| w.write_all(b"x")).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("out.npz: is a directory"), "{msg}");
        assert_eq!(
            std::fs::read_dir(&d).unwrap().count(),
            1,
            "left a file behind"
        );
        // a rename that fails (here: onto a non-empty directory made after the check) cleans up
        let f = AtomicFile::create(&d.join("late")).unwrap();
        std::fs::create_dir_all(d.join("late/x")).unwrap();
        assert!(f.commit().is_err());
        assert_eq!(
            std::fs::read_dir(&d).unwrap().count(),
            2,
            "left a file behind"
        );
        // the temporary file cannot be created (its name, longer than the target's, is over the
        // file system's 255 bytes; this fails for root too): the message names the output, not
        // the hidden temporary file
        let long = d.join("x".repeat(250));
        let msg = AtomicFile::create(&long)
            .err()
            .expect("too long")
            .to_string();
        assert!(msg.starts_with(&format!("{}: ", long.display())), "{msg}");
        assert!(msg.contains("cannot write in"), "{msg}");
        assert!(!msg.contains(".tmp"), "{msg}");
        assert_eq!(
            std::fs::read_dir(&d).unwrap().count(),
            2,
            "left a file behind"
        );
    }

    #[test]
    fn missing_directory_is_a_clear_error() {
        let e = AtomicFile::create(Path::new("/nonexistent-dir-xyz/out.npz"))
            .err()
            .unwrap();
        let msg = e.to_string();
        assert!(msg.starts_with("/nonexistent-dir-xyz/out.npz: "), "{msg}");
        assert!(msg.contains("does not exist"), "{msg}");
    }
}
