//! Files that are either wholly old or wholly new: write a sibling temp file, sync, rename.

use anyhow::{Context, Result};
use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

/// Test hook for crash tests: with `FAULTFLOW_EXIT_IN_WRITE=N` the process exits (status 137,
/// as if killed) half-way through its N-th atomic write, leaving a half-written temporary
/// file, as a SIGKILL or a power cut there would.
pub const EXIT_IN_WRITE: &str = "FAULTFLOW_EXIT_IN_WRITE";

static WRITES: AtomicU64 = AtomicU64::new(0);

fn exit_here() -> bool {
    let n = WRITES.fetch_add(1, Ordering::Relaxed) + 1;
    std::env::var(EXIT_IN_WRITE)
        .ok()
        .and_then(|v| v.parse::<u64>().ok())
        .is_some_and(|at| at == n)
}

/// Writes `bytes` to `path` atomically (a crash leaves the previous content). A failed
/// write removes its temporary file, and temporary files an earlier, killed writer of the
/// same path left behind are removed first: a full disk is not filled further, and a rerun
/// after freeing space starts clean.
pub fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let prefix = format!(".{name}.tmp");
    remove_stale(dir, &prefix);
    let tmp = dir.join(format!("{prefix}{}", std::process::id()));
    let written = (|| -> Result<()> {
        let mut f = std::fs::File::create(&tmp)
            .with_context(|| format!("cannot write {}", tmp.display()))?;
        if exit_here() {
            let _ = f.write_all(&bytes[..bytes.len() / 2]);
            std::process::exit(137);
        }
        f.write_all(bytes)
            .with_context(|| format!("cannot write {}", tmp.display()))?;
        f.sync_all()
            .with_context(|| format!("cannot write {}", tmp.display()))?;
        drop(f);
        std::fs::rename(&tmp, path).with_context(|| format!("cannot replace {}", path.display()))
    })();
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

/// Removes `prefix*` files in `dir` (temporary files of writers that were killed).
fn remove_stale(dir: &Path, prefix: &str) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let n = e.file_name();
        let n = n.to_string_lossy();
        if n.starts_with(prefix) && n[prefix.len()..].bytes().all(|b| b.is_ascii_digit()) {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

/// [`write`] for a JSON value, pretty-printed.
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<()> {
    let mut text = serde_json::to_string_pretty(value)?;
    text.push('\n');
    write(path, text.as_bytes())
}

#[cfg(test)]
mod tests {
    #[test]
    fn replaces_whole_file() {
        let dir = std::env::temp_dir().join(format!("ff-atomic-{}", std::process::id()));
        let p = dir.join("a/b.txt");
        super::write(&p, b"first").unwrap();
        super::write(&p, b"second").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"second");
        let leftovers = std::fs::read_dir(p.parent().unwrap()).unwrap().count();
        assert_eq!(leftovers, 1);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_failed_write_leaves_no_temporary_file() {
        let dir = std::env::temp_dir().join(format!("ff-atomic-fail-{}", std::process::id()));
        // A directory where the file should go: the rename fails after the data is written.
        let p = dir.join("taken");
        std::fs::create_dir_all(p.join("inside")).unwrap();
        let e = super::write(&p, b"data").unwrap_err();
        assert!(format!("{e:#}").contains("cannot replace"), "{e:#}");
        let names: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, ["taken"]);
        // A killed writer's leftover is removed by the next write of the same file.
        let q = dir.join("file.bin");
        std::fs::write(dir.join(".file.bin.tmp99999999"), b"half").unwrap();
        std::fs::write(dir.join(".file.bin.tmpx"), b"not ours").unwrap();
        super::write(&q, b"whole").unwrap();
        assert!(!dir.join(".file.bin.tmp99999999").exists());
        assert!(dir.join(".file.bin.tmpx").exists());
        assert_eq!(std::fs::read(&q).unwrap(), b"whole");
        std::fs::remove_dir_all(dir).unwrap();
    }
}
