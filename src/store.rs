//! Durable file writes: a file that matters is written to a temporary name, flushed to
//! disk, then renamed over its final name, so readers never see half of it.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// Suffix of in-progress temporary files; anything ending in it is debris of a crash.
pub const TMP_SUFFIX: &str = ".tmp";

/// The temporary sibling used while writing `path`.
pub fn temp_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().map(|n| n.to_os_string()).unwrap_or_default();
    name.push(format!(".{}{TMP_SUFFIX}", std::process::id()));
    path.with_file_name(name)
}

/// Writes `bytes` to `path` atomically (temporary file, fsync, rename, fsync of the directory).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = temp_path(path);
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        drop(f);
        std::fs::rename(&tmp, path)?;
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            // Persist the rename itself; not every filesystem allows opening a directory.
            if let Ok(d) = std::fs::File::open(dir) {
                let _ = d.sync_all();
            }
        }
        Ok(())
    })();
    result.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        Error::io(path, e)
    })
}

/// How old a temporary file without a readable writer must be to count as debris.
const UNOWNED_TEMP_AGE: std::time::Duration = std::time::Duration::from_secs(3600);

/// Removes temporary files left in `dir` by interrupted writes; returns how many. A file
/// whose writer (the process id in its name, see [`temp_path`]) still runs is another
/// process's write in progress and stays; one whose writer cannot be told (no id in the
/// name, or no `/proc` to ask) counts as debris only once it is an hour old.
pub fn remove_stale_temps(dir: &Path) -> Result<usize> {
    let mut removed = 0;
    // Whether writers can be asked after at all: once, not once a file.
    let proc_fs = Path::new("/proc/self").exists();
    for entry in std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))? {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let name = entry.file_name();
        let Some(stem) = name.to_str().and_then(|n| n.strip_suffix(TMP_SUFFIX)) else {
            continue;
        };
        if is_debris(stem, &entry.path(), proc_fs) {
            std::fs::remove_file(entry.path()).map_err(|e| Error::io(entry.path(), e))?;
            removed += 1;
        }
    }
    Ok(removed)
}

/// Whether the temporary file at `path` (named `stem` + [`TMP_SUFFIX`]) was left by a
/// writer that is gone; `proc_fs` says whether `/proc` can tell which processes run.
fn is_debris(stem: &str, path: &Path, proc_fs: bool) -> bool {
    let writer = stem.rsplit_once('.').and_then(|(_, pid)| pid.parse::<u32>().ok());
    match writer {
        Some(pid) if proc_fs => !Path::new("/proc").join(pid.to_string()).exists(),
        _ => std::fs::metadata(path)
            .and_then(|m| m.modified())
            .ok()
            .and_then(|t| t.elapsed().ok())
            .is_some_and(|age| age >= UNOWNED_TEMP_AGE),
    }
}

/// Peak resident memory of this process in bytes (Linux `VmHWM`), if the platform tells.
pub fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atomic_write_replaces_and_leaves_no_temp() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.cbor");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn only_temps_whose_writer_is_gone_are_removed() {
        let dir = tempfile::tempdir().unwrap();
        let at = |n: &str| dir.path().join(n);
        // This process is alive: its temp is a write in progress.
        let live = temp_path(&at("a.cbor"));
        std::fs::write(&live, b"in progress").unwrap();
        // No process has this id (above Linux's largest pid_max).
        let gone = at("b.cbor.4294967295.tmp");
        std::fs::write(&gone, b"debris").unwrap();
        // No id: removed once an hour old, not before.
        let fresh = at("c.tmp");
        std::fs::write(&fresh, b"?").unwrap();
        let old = at("d.tmp");
        std::fs::write(&old, b"?").unwrap();
        let hour_ago = std::time::SystemTime::now() - UNOWNED_TEMP_AGE - std::time::Duration::from_secs(60);
        std::fs::File::options()
            .write(true)
            .open(&old)
            .unwrap()
            .set_modified(hour_ago)
            .unwrap();
        // Not a temp at all.
        std::fs::write(at("e.cbor"), b"data").unwrap();
        let removed = remove_stale_temps(dir.path()).unwrap();
        let left: std::collections::BTreeSet<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        if Path::new("/proc/self").exists() {
            assert_eq!(removed, 2, "left {left:?}");
            assert!(live.exists() && !gone.exists());
        } else {
            // Without /proc neither id can be checked: both are fresh, so both stay.
            assert_eq!(removed, 1, "left {left:?}");
        }
        assert!(
            fresh.exists() && !old.exists() && at("e.cbor").exists(),
            "left {left:?}"
        );
    }

    #[test]
    fn write_into_missing_directory_names_the_path() {
        let e = write_atomic(Path::new("/nonexistent-dir/x.cbor"), b"x").unwrap_err();
        assert!(e.to_string().contains("/nonexistent-dir/x.cbor"), "{e}");
    }
}
