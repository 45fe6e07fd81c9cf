//! COLMAP's incremental mapper on the demo's database: finding `colmap`,
//! the command line, and the registered images of the models it builds.
use std::ffi::OsString;
use std::fs::{self, File};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use super::error::{DemoError, Result};
use super::views::image_folder;

/// Names of the COLMAP executable searched on PATH.
const EXECUTABLES: &[&str] = if cfg!(windows) { &["colmap.exe", "COLMAP.bat"] } else { &["colmap"] };

/// The database in the output folder.
pub fn database_path(output: &Path) -> PathBuf {
    output.join("database.db")
}

/// Where the mapper writes its models (`sparse/0`, `sparse/1`, ...).
pub fn sparse_folder(output: &Path) -> PathBuf {
    output.join("sparse")
}

/// The mapper's log (its stdout and stderr).
pub fn log_path(output: &Path) -> PathBuf {
    output.join("mapper.log")
}

/// The first COLMAP executable on PATH.
pub fn find_colmap() -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path).flat_map(|dir| EXECUTABLES.iter().map(move |name| dir.join(name))).find(|p| is_executable(p))
}

#[cfg(unix)]
fn is_executable(path: &Path) -> bool {
    use std::os::unix::fs::PermissionsExt;
    path.metadata().is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
}

#[cfg(not(unix))]
fn is_executable(path: &Path) -> bool {
    path.is_file()
}

/// `mapper --database_path DIR/database.db --image_path DIR/images --output_path DIR/sparse`.
pub fn mapper_arguments(output: &Path) -> Vec<OsString> {
    let mut args: Vec<OsString> = vec!["mapper".into()];
    for (flag, path) in
        [("--database_path", database_path(output)), ("--image_path", image_folder(output)), ("--output_path", sparse_folder(output))]
    {
        args.push(flag.into());
        args.push(path.into_os_string());
    }
    args
}

/// The command a user would type (paths with spaces quoted).
pub fn command_line(colmap: &Path, output: &Path) -> String {
    std::iter::once(colmap.as_os_str().to_owned())
        .chain(mapper_arguments(output))
        .map(|a| {
            let a = a.to_string_lossy().into_owned();
            if a.contains(char::is_whitespace) {
                format!("'{a}'")
            } else {
                a
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}

/// One model the mapper built.
#[derive(Clone, Debug)]
pub struct Model {
    /// The model's folder (`DIR/sparse/N`).
    pub path: PathBuf,
    /// Images registered in it.
    pub registered: u64,
}

/// Run the mapper (output into [`log_path`]) and read the models it built.
pub fn run_mapper(colmap: &Path, output: &Path) -> Result<Vec<Model>> {
    let sparse = sparse_folder(output);
    fs::create_dir_all(&sparse).map_err(|e| DemoError::io(&sparse, e))?;
    let log = log_path(output);
    let file = File::create(&log).map_err(|e| DemoError::io(&log, e))?;
    let err_file = file.try_clone().map_err(|e| DemoError::io(&log, e))?;
    let failed = |reason: String| DemoError::Mapper { command: command_line(colmap, output), reason };
    let status = Command::new(colmap)
        .args(mapper_arguments(output))
        .stdin(Stdio::null())
        .stdout(file)
        .stderr(err_file)
        .status()
        .map_err(|e| failed(format!("cannot start it: {e}")))?;
    if !status.success() {
        let why = mapper_verdict(&log).map(|v| format!(" ({v})")).unwrap_or_default();
        return Err(failed(format!("{status}{why}; its output is in {}", log.display())));
    }
    models(&sparse)
}

/// The mapper's own account of a failure: the last lines of its log that
/// report an outcome (`=> No good initial image pair found.`, `ERROR: ...`).
fn mapper_verdict(log: &Path) -> Option<String> {
    let text = fs::read_to_string(log).ok()?;
    let verdicts: Vec<&str> = text
        .lines()
        .map(str::trim)
        .filter(|l| l.starts_with("=>") || l.starts_with("ERROR"))
        .map(|l| l.trim_start_matches("=>").trim())
        .collect();
    (!verdicts.is_empty()).then(|| verdicts[verdicts.len().saturating_sub(2)..].join("; "))
}

/// The models in a mapper output folder, in COLMAP's order (0, 1, ...).
pub fn models(sparse: &Path) -> Result<Vec<Model>> {
    let entries = fs::read_dir(sparse).map_err(|e| DemoError::io(sparse, e))?;
    let mut numbered = Vec::new();
    for entry in entries {
        let path = entry.map_err(|e| DemoError::io(sparse, e))?.path();
        let number = path.file_name().and_then(|n| n.to_str()).and_then(|n| n.parse::<u64>().ok());
        if let (Some(number), true) = (number, path.join("images.bin").is_file()) {
            numbered.push((number, path));
        }
    }
    numbered.sort();
    numbered.into_iter().map(|(_, path)| Ok(Model { registered: registered_images(&path.join("images.bin"))?, path })).collect()
}

/// The number of registered images of a model: the little-endian `u64`
/// that COLMAP's `images.bin` starts with.
pub fn registered_images(images_bin: &Path) -> Result<u64> {
    let mut count = [0u8; 8];
    let mut file = File::open(images_bin).map_err(|e| DemoError::io(images_bin, e))?;
    file.read_exact(&mut count).map_err(|_| DemoError::ModelFile(images_bin.to_path_buf()))?;
    Ok(u64::from_le_bytes(count))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn models_are_read_in_order_with_their_image_counts() {
        let dir = tempfile::tempdir().unwrap();
        for (name, count) in [("1", 3u64), ("0", 7), ("notes", 9)] {
            fs::create_dir(dir.path().join(name)).unwrap();
            let mut bytes = count.to_le_bytes().to_vec();
            bytes.extend([0u8; 16]); // the images themselves, not read
            fs::write(dir.path().join(name).join("images.bin"), bytes).unwrap();
        }
        let found: Vec<(String, u64)> = models(dir.path())
            .unwrap()
            .into_iter()
            .map(|m| (m.path.file_name().unwrap().to_string_lossy().into_owned(), m.registered))
            .collect();
        assert_eq!(found, [("0".to_string(), 7), ("1".to_string(), 3)]);
    }

    #[test]
    fn a_truncated_images_bin_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("images.bin");
        fs::write(&path, [1u8, 0, 0]).unwrap();
        assert!(matches!(registered_images(&path), Err(DemoError::ModelFile(_))));
    }

    #[test]
    fn a_failed_run_is_explained_by_the_mapper_log() {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("mapper.log");
        fs::write(&log, "Loading database\n  => No good initial image pair found.\n\nElapsed time: 0.04 [minutes]\nERROR: failed to create sparse model\n").unwrap();
        assert_eq!(mapper_verdict(&log).unwrap(), "No good initial image pair found.; ERROR: failed to create sparse model");
    }

    #[test]
    fn the_command_line_names_the_demo_folders() {
        let line = command_line(Path::new("colmap"), Path::new("out dir"));
        assert_eq!(
            line,
            "colmap mapper --database_path 'out dir/database.db' --image_path 'out dir/images' --output_path 'out dir/sparse'"
        );
    }
}
