//! Atomic file writes: results and checkpoints are never half-written. The one writer of the
//! project: the host's results and checkpoints, and plugins' own files (MOC's `save_to`).

use std::io::Write;
use std::path::Path;

/// Writes `bytes` to `path` atomically: a temporary file with a unique name in the same
/// directory (`tempfile`, so two threads or processes writing one path never share it), fsync,
/// rename over `path`, fsync of the directory. A reader sees the old or the new content, never
/// a mix, also after a crash. Creates the directory if needed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir)?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    // Dropped on an error before `persist`: the temporary file is removed.
    let mut tmp = tempfile::Builder::new()
        .prefix(&format!(".{name}."))
        .suffix(".tmp")
        .tempfile_in(dir)?;
    tmp.write_all(bytes)?;
    tmp.as_file().sync_all()?;
    tmp.persist(path).map_err(|e| e.error)?;
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parallel_writers_of_one_path_never_mix_and_leave_no_temp_files() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("status.json");
        // Each thread writes its own 64 KiB pattern many times; with a shared temp name
        // (the old `.name.tmp-PID`) two threads truncate and rename each other's file.
        std::thread::scope(|s| {
            for t in 0..4u8 {
                let path = &path;
                s.spawn(move || {
                    let bytes = vec![b'a' + t; 64 * 1024];
                    for _ in 0..50 {
                        write_atomic(path, &bytes).unwrap();
                    }
                });
            }
        });
        let got = std::fs::read(&path).unwrap();
        assert_eq!(got.len(), 64 * 1024);
        assert!(got.iter().all(|b| *b == got[0]), "mixed content");
        let names: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, ["status.json"], "temporary files left behind");
    }
}
