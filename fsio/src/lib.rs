//! Atomic file replacement: the one way the workspace writes a file that a reader, or a crash, must
//! never see half-written (weights, checkpoints, charts, endpoint files, credentials).
//!
//! The bytes go to a hidden temporary file in the target's own folder (a rename is atomic only within
//! one file system), which is fsynced and renamed over the target; then the folder is fsynced so that
//! the rename itself survives a power cut. A reader sees the old file or the new one, never a mix; on
//! any error the temporary file is removed and the old file is left as it was.

use std::fs::File;
use std::io::{self, Write};
use std::path::Path;

/// Replaces `path` with `bytes` atomically and durably (see the module doc).
///
/// Errors keep the `io::ErrorKind` of the failing step and say which step and file it was.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    // What `File::create` gives (0666 less the umask).
    write_atomic_mode(path, bytes, 0o666)
}

/// As [`write_atomic`], for secrets: the file is created with mode 0600 and never exists, not even
/// as its temporary, with a wider one.
pub fn write_private(path: &Path, bytes: &[u8]) -> io::Result<()> {
    write_atomic_mode(path, bytes, 0o600)
}

fn write_atomic_mode(path: &Path, bytes: &[u8], mode: u32) -> io::Result<()> {
    let name = path.file_name().ok_or_else(|| {
        io::Error::new(io::ErrorKind::InvalidInput, format!("{} names no file to write", path.display()))
    })?;
    let dir = parent_dir(path);
    let context =
        |what: &str, e: io::Error| io::Error::new(e.kind(), format!("{what} {}: {e}", path.display()));
    let prefix = format!(".{}.", name.to_string_lossy());
    let mut builder = tempfile::Builder::new();
    builder.prefix(&prefix).suffix(".tmp");
    // Temporary files are private (0600) unless told otherwise; the file keeps the temporary's mode.
    #[cfg(unix)]
    builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(mode));
    #[cfg(not(unix))]
    let _ = mode;
    // Dropping `tmp` (on any early return) deletes the temporary file.
    let mut tmp = builder.tempfile_in(dir).map_err(|e| context("creating a temporary file beside", e))?;
    tmp.write_all(bytes).map_err(|e| context("writing a temporary file for", e))?;
    tmp.as_file().sync_all().map_err(|e| context("syncing a temporary file for", e))?;
    tmp.persist(path).map_err(|e| context("renaming a temporary file onto", e.error))?;
    sync_dir(dir).map_err(|e| context("syncing the folder of", e))
}

/// Fsyncs the folder `dir`, making renames and new entries in it durable. A file system that cannot
/// sync folders (it answers `InvalidInput` or `Unsupported`) is not an error.
pub fn sync_dir(dir: &Path) -> io::Result<()> {
    match File::open(dir).and_then(|d| d.sync_all()) {
        Err(e) if matches!(e.kind(), io::ErrorKind::InvalidInput | io::ErrorKind::Unsupported) => Ok(()),
        other => other,
    }
}

/// The folder `path` lies in (`.` for a bare file name).
fn parent_dir(path: &Path) -> &Path {
    path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Read;

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn writes_and_overwrites_atomically_leaving_no_temporary_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("state.json");
        write_atomic(&path, b"old").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        // A reader that opened the old file keeps reading the old bytes: the new file is a new inode
        // renamed over the name, never the old one rewritten in place.
        let mut reader = File::open(&path).unwrap();
        write_atomic(&path, b"new and longer").unwrap();
        let mut seen = String::new();
        reader.read_to_string(&mut seen).unwrap();
        assert_eq!(seen, "old");
        assert_eq!(std::fs::read(&path).unwrap(), b"new and longer");
        assert_eq!(names(dir.path()), ["state.json"]);
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let created = dir.path().join("created");
            File::create(&created).unwrap();
            let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
            assert_eq!(mode(&path), mode(&created), "not the mode File::create gives");
        }
    }

    #[test]
    fn a_failed_write_leaves_nothing_behind_and_says_where() {
        let dir = tempfile::tempdir().unwrap();
        let err = write_atomic(&dir.path().join("missing/x.bin"), b"x").unwrap_err();
        assert_eq!(err.kind(), io::ErrorKind::NotFound);
        assert!(err.to_string().contains("missing/x.bin"), "{err}");
        // The target is a folder: the rename fails, and the temporary file is removed.
        std::fs::create_dir(dir.path().join("sub")).unwrap();
        std::fs::write(dir.path().join("sub/keep"), b"k").unwrap();
        assert!(write_atomic(&dir.path().join("sub"), b"x").is_err());
        assert_eq!(names(dir.path()), ["sub"]);
        assert!(write_atomic(Path::new("/"), b"x").unwrap_err().to_string().contains("names no file"));
    }

    #[cfg(unix)]
    #[test]
    fn a_private_file_is_created_0600_and_replaced_whole() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("secret.toml");
        write_private(&path, b"one").unwrap();
        write_private(&path, b"two").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"two");
        assert_eq!(std::fs::metadata(&path).unwrap().permissions().mode() & 0o777, 0o600);
        assert_eq!(names(dir.path()), ["secret.toml"], "no temporary left behind");
    }
}
