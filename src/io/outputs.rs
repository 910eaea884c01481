//! Guards that keep outputs from destroying data: an output may not be, contain or lie inside an
//! input ([`overlap`]), and a directory output is built beside its target and moved into it only
//! once complete ([`StagedDir`]), so a failure leaves the previous result as it was.

use super::{IoError, Result};
use std::path::{Component, Path, PathBuf};

/// How an output path relates to an input path, if it touches it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Overlap {
    /// The same file or directory.
    Same,
    /// The output lies inside the input directory.
    Inside,
    /// The output is a directory that contains the input.
    Contains,
}

impl Overlap {
    pub fn describe(self) -> &'static str {
        match self {
            Overlap::Same => "is the input",
            Overlap::Inside => "lies inside the input",
            Overlap::Contains => "contains the input",
        }
    }
}

/// The absolute, symlink-free form of a path that may not exist yet: the longest existing
/// ancestor is canonicalised and the rest appended (with `.` and `..` resolved by name).
pub fn resolve(path: &Path) -> PathBuf {
    let abs = if path.is_absolute() {
        path.to_path_buf()
    } else {
        std::env::current_dir()
            .unwrap_or_else(|_| PathBuf::from("/"))
            .join(path)
    };
    // lexical normalisation first, so that `a/../b` never canonicalises through `a`
    let mut norm = PathBuf::new();
    for c in abs.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                norm.pop();
            }
            other => norm.push(other.as_os_str()),
        }
    }
    let mut existing = norm.as_path();
    let mut rest: Vec<&std::ffi::OsStr> = Vec::new();
    loop {
        if let Ok(c) = existing.canonicalize() {
            let mut out = c;
            for r in rest.iter().rev() {
                out.push(r);
            }
            return out;
        }
        match (existing.parent(), existing.file_name()) {
            (Some(p), Some(n)) => {
                rest.push(n);
                existing = p;
            }
            _ => return norm,
        }
    }
}

/// Whether `output` is, lies inside or contains `input` (compared in [`resolve`]d form).
pub fn overlap(output: &Path, input: &Path) -> Option<Overlap> {
    let (o, i) = (resolve(output), resolve(input));
    if o == i {
        Some(Overlap::Same)
    } else if o.starts_with(&i) {
        Some(Overlap::Inside)
    } else if i.starts_with(&o) {
        Some(Overlap::Contains)
    } else {
        None
    }
}

/// The name of the entry of directory `dir` that is or holds `path`, if `path` lies inside `dir`
/// (compared in [`resolve`]d form): which of a directory's outputs would overwrite `path`.
pub fn entry_holding(dir: &Path, path: &Path) -> Option<String> {
    let (d, p) = (resolve(dir), resolve(path));
    let rel = p.strip_prefix(&d).ok()?;
    rel.components()
        .next()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
}

/// A directory output under construction: files go into a hidden sibling of the target
/// (`.NAME.PID.partial`), and [`StagedDir::commit`] moves them into the target. Dropped without
/// commit (a failure), the staging directory is removed and the target is untouched.
pub struct StagedDir {
    target: PathBuf,
    stage: PathBuf,
    committed: bool,
}

impl StagedDir {
    /// Creates the staging directory beside `target` (and the target's parents). The target
    /// may exist (it must be a directory) and is not touched until commit.
    pub fn create(target: &Path) -> Result<Self> {
        if target.exists() && !target.is_dir() {
            return Err(IoError::format(
                target,
                "exists and is not a directory (the output here is a directory)",
            ));
        }
        let name = target
            .file_name()
            .filter(|n| !n.is_empty() && *n != "." && *n != "..")
            .map(|n| n.to_string_lossy().into_owned());
        let name = match name {
            Some(n) => n,
            None => {
                return Err(IoError::format(
                    target,
                    "name the output directory (not '.', '..' or a root)",
                ))
            }
        };
        let parent = match target.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        super::create_dir_all(&parent)?;
        let stage = parent.join(format!(".{name}.{}.partial", std::process::id()));
        if stage.exists() {
            let _ = std::fs::remove_dir_all(&stage);
        }
        std::fs::create_dir(&stage).map_err(|e| {
            IoError::format(
                target,
                format!(
                    "cannot create the output beside it in {}: {}",
                    parent.display(),
                    super::describe_os_error(&e)
                ),
            )
        })?;
        Ok(StagedDir {
            target: target.to_path_buf(),
            stage,
            committed: false,
        })
    }

    /// Where the output is built.
    pub fn path(&self) -> &Path {
        &self.stage
    }

    /// `p` (a path inside the staging directory) as it will be named after commit.
    pub fn rebase(&self, p: &Path) -> PathBuf {
        match p.strip_prefix(&self.stage) {
            Ok(rel) => self.target.join(rel),
            Err(_) => p.to_path_buf(),
        }
    }

    /// `p` (a path inside the target) as it is named while the output is being built: the
    /// inverse of [`StagedDir::rebase`].
    pub fn staged(&self, p: &Path) -> PathBuf {
        match p.strip_prefix(&self.target) {
            Ok(rel) => self.stage.join(rel),
            Err(_) => p.to_path_buf(),
        }
    }

    /// Publishes the output. A new target is the staging directory renamed (atomic). An
    /// existing one gets each staged entry renamed over its namesake, and then loses the
    /// entries for which `stale` says "an output of this kind" that the new output does not
    /// have (an earlier run's extra frames); other files in it are left alone.
    pub fn commit(mut self, stale: impl Fn(&str) -> bool) -> Result<()> {
        super::publish_pending_under(&self.stage)?;
        if !self.target.exists() {
            std::fs::rename(&self.stage, &self.target).map_err(|e| IoError::os(&self.target, e))?;
            self.committed = true;
            return Ok(());
        }
        let mut fresh = std::collections::HashSet::new();
        for entry in std::fs::read_dir(&self.stage).map_err(|e| IoError::os(&self.target, e))? {
            let entry = entry.map_err(|e| IoError::os(&self.target, e))?;
            let name = entry.file_name();
            let to = self.target.join(&name);
            if to.is_dir() && !to.is_symlink() {
                std::fs::remove_dir_all(&to).map_err(|e| IoError::os(&to, e))?;
            }
            std::fs::rename(entry.path(), &to).map_err(|e| IoError::os(&to, e))?;
            fresh.insert(name);
        }
        for entry in std::fs::read_dir(&self.target).map_err(|e| IoError::os(&self.target, e))? {
            let entry = entry.map_err(|e| IoError::os(&self.target, e))?;
            let name = entry.file_name();
            if fresh.contains(&name) || !stale(&name.to_string_lossy()) {
                continue;
            }
            let p = entry.path();
            let r = if p.is_dir() && !p.is_symlink() {
                std::fs::remove_dir_all(&p)
            } else {
                std::fs::remove_file(&p)
            };
            r.map_err(|e| IoError::os(&p, e))?;
        }
        let _ = std::fs::remove_dir_all(&self.stage);
        self.committed = true;
        Ok(())
    }
}

impl Drop for StagedDir {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.stage);
        }
    }
}

/// `msg` with every staging directory of this process (`.NAME.PID.partial`) written as the
/// output it stands for (`NAME`): errors name the real output, never the hidden folder.
pub fn unstage(msg: &str) -> String {
    let tag = format!(".{}.partial", std::process::id());
    let mut out = String::with_capacity(msg.len());
    let mut rest = msg;
    while let Some(i) = rest.find(&tag) {
        // the component's start: the '.' after the last separator before the tag
        let head = &rest[..i];
        let start = head
            .rfind(|c: char| c == '/' || c == '\\' || c.is_whitespace() || c == '\'' || c == '"')
            .map_or(0, |k| k + 1);
        if head[start..].starts_with('.') && head.len() > start + 1 {
            out.push_str(&head[..start]);
            out.push_str(&head[start + 1..]);
        } else {
            out.push_str(head);
            out.push_str(&tag);
        }
        rest = &rest[i + tag.len()..];
    }
    out.push_str(rest);
    out
}

/// Whether a file name is `PREFIX` + at least five digits + one of `exts`, or one of `names`:
/// the files a numbered series of outputs consists of (for [`StagedDir::commit`]'s `stale`).
pub fn is_series_file(name: &str, prefix: &str, exts: &[&str], names: &[&str]) -> bool {
    names.contains(&name)
        || exts.iter().any(|ext| {
            name.strip_suffix(ext)
                .and_then(|s| s.strip_prefix(prefix))
                .is_some_and(|d| d.len() >= 5 && d.bytes().all(|b| b.is_ascii_digit()))
        })
}

#[cfg(test)]
mod tests {
    use super::super::tests::tmpdir;
    use super::*;

    #[test]
    fn staging_folders_are_named_as_their_outputs_in_messages() {
        let pid = std::process::id();
        let msg = format!("./.up.{pid}.partial/frame_00003.npz: cannot write: no space left");
        assert_eq!(
            unstage(&msg),
            "./up/frame_00003.npz: cannot write: no space left"
        );
        let two = format!("'.a.b.{pid}.partial/x' and /t/.c.{pid}.partial");
        assert_eq!(unstage(&two), "'a.b/x' and /t/c");
        // another process's staging folder, or a plain dotted name, is left as it is
        let other = format!(".up.{}.partial/x and .hidden", pid + 1);
        assert_eq!(unstage(&other), other);
    }

    #[test]
    fn overlap_compares_resolved_paths() {
        let d = tmpdir("overlap");
        std::fs::create_dir_all(d.join("seq")).unwrap();
        std::fs::write(d.join("seq/frame_00000.npz"), b"x").unwrap();
        let seq = d.join("seq");
        assert_eq!(overlap(&seq, &seq), Some(Overlap::Same));
        assert_eq!(overlap(&d.join("seq/./"), &seq), Some(Overlap::Same));
        assert_eq!(overlap(&d.join("x/../seq"), &seq), Some(Overlap::Same));
        assert_eq!(
            overlap(&d.join("seq/frame_00000.npz"), &seq),
            Some(Overlap::Inside)
        );
        assert_eq!(
            overlap(&d.join("seq/new/out.npz"), &seq),
            Some(Overlap::Inside)
        );
        assert_eq!(
            overlap(&d, &d.join("seq/frame_00000.npz")),
            Some(Overlap::Contains)
        );
        assert_eq!(overlap(&d.join("seq2"), &seq), None);
        assert_eq!(overlap(&d.join("out"), &seq), None);
        // through a symbolic link
        std::os::unix::fs::symlink(&seq, d.join("link")).unwrap();
        assert_eq!(overlap(&d.join("link"), &seq), Some(Overlap::Same));
        assert_eq!(
            overlap(
                &d.join("link/frame_00000.npz"),
                &seq.join("frame_00000.npz")
            ),
            Some(Overlap::Same)
        );
    }

    #[test]
    fn staged_dir_keeps_the_old_output_on_failure_and_replaces_it_on_success() {
        let d = tmpdir("staged");
        let out = d.join("out");
        std::fs::create_dir_all(&out).unwrap();
        for f in [
            "frame_00000.npz",
            "frame_00001.npz",
            "frame_00002.npz",
            "notes.txt",
        ] {
            std::fs::write(out.join(f), b"old").unwrap();
        }
        // a failure: the staging directory goes, the old output stays whole
        {
            let s = StagedDir::create(&out).unwrap();
            std::fs::write(s.path().join("frame_00000.npz"), b"new").unwrap();
        }
        let names = |dir: &Path| {
            let mut v: Vec<String> = std::fs::read_dir(dir)
                .unwrap()
                .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect();
            v.sort();
            v
        };
        assert_eq!(names(&d), vec!["out"]);
        assert_eq!(std::fs::read(out.join("frame_00000.npz")).unwrap(), b"old");
        // a success with fewer frames: replaced, stale frames removed, other files kept
        let s = StagedDir::create(&out).unwrap();
        std::fs::write(s.path().join("frame_00000.npz"), b"new").unwrap();
        std::fs::write(s.path().join("frame_00001.npz"), b"new").unwrap();
        assert_eq!(
            s.rebase(&s.path().join("frame_00001.npz")),
            out.join("frame_00001.npz")
        );
        assert_eq!(
            s.staged(&out.join("frame_00001.npz")),
            s.path().join("frame_00001.npz")
        );
        s.commit(|n| is_series_file(n, "frame_", &[".npz"], &[]))
            .unwrap();
        assert_eq!(names(&d), vec!["out"]);
        assert_eq!(
            names(&out),
            vec!["frame_00000.npz", "frame_00001.npz", "notes.txt"]
        );
        assert_eq!(std::fs::read(out.join("frame_00001.npz")).unwrap(), b"new");
        // a new target is the staging directory renamed
        let fresh = d.join("fresh");
        let s = StagedDir::create(&fresh).unwrap();
        std::fs::write(s.path().join("a.npz"), b"a").unwrap();
        s.commit(|_| true).unwrap();
        assert_eq!(names(&fresh), vec!["a.npz"]);
        // a file in the way is an error naming it
        std::fs::write(d.join("file"), b"x").unwrap();
        let e = StagedDir::create(&d.join("file"))
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("not a directory"), "{e}");
        assert!(StagedDir::create(Path::new(".")).is_err());
    }

    #[test]
    fn series_names() {
        assert!(is_series_file(
            "frame_00003.npz",
            "frame_",
            &[".npz", ".vtp"],
            &[]
        ));
        assert!(is_series_file(
            "frame_123456.vtp",
            "frame_",
            &[".npz", ".vtp"],
            &[]
        ));
        assert!(!is_series_file("frame_3.npz", "frame_", &[".npz"], &[]));
        assert!(!is_series_file("notes.txt", "frame_", &[".npz"], &[]));
        assert!(is_series_file(
            "frames.pvd",
            "frame_",
            &[".npz"],
            &["frames.pvd"]
        ));
    }
}
