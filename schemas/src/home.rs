//! Where an installation's files are: the folder holding `models/` (and `assets/`), against which the
//! model and asset paths of every stage and tool resolve, whatever the current folder.
//!
//! The home is the first of:
//! 1. `$TROUPE_HOME` (an error when it is set but holds no `models/`);
//! 2. an ancestor of the running executable's folder that holds `models/` (a build inside the
//!    repository: `target/release/troupe` finds the repository), or `../share/troupe` beside that
//!    folder (an installation by `tools/install.sh PREFIX`: `PREFIX/bin`, `PREFIX/share/troupe`);
//! 3. the repository the executable was built in, while it is still there.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The environment variable that names the home explicitly.
pub const HOME_ENV: &str = "TROUPE_HOME";

/// Why no home was found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HomeError {
    #[error("{HOME_ENV}={0} holds no `models/` folder; point it at a Troupe repository or installation (the folder with `models/` and `assets/`), or unset it")]
    NoModelsInEnv(PathBuf),
    #[error("no Troupe home found: no `models/` above the executable {exe}, beside it in `../share/troupe`, or in the repository it was built in ({built}); set {HOME_ENV} to the folder holding `models/`")]
    NotFound { exe: PathBuf, built: PathBuf },
}

fn is_home(dir: &Path) -> bool {
    dir.join("models").is_dir()
}

/// The repository this crate was built in (its manifest's parent folder).
fn built_in() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default()
}

/// Finds the home from `env` (the value of [`HOME_ENV`]) and the executable's path.
pub fn find_home(env: Option<PathBuf>, exe: Option<PathBuf>) -> Result<PathBuf, HomeError> {
    if let Some(dir) = env.filter(|d| !d.as_os_str().is_empty()) {
        return if is_home(&dir) {
            Ok(dir)
        } else {
            Err(HomeError::NoModelsInEnv(dir))
        };
    }
    let exe = exe.unwrap_or_default();
    if let Some(bin) = exe.parent() {
        if let Some(dir) = bin.ancestors().find(|d| is_home(d)) {
            return Ok(dir.to_path_buf());
        }
        let share = bin.join("..").join("share").join("troupe");
        if is_home(&share) {
            return Ok(share);
        }
    }
    let built = built_in();
    if is_home(&built) {
        return Ok(built);
    }
    Err(HomeError::NotFound { exe, built })
}

/// This process's home (looked up once).
pub fn home() -> Result<&'static Path, HomeError> {
    static HOME: OnceLock<Result<PathBuf, HomeError>> = OnceLock::new();
    HOME.get_or_init(|| {
        let exe = std::env::current_exe()
            .ok()
            .map(|e| e.canonicalize().unwrap_or(e));
        find_home(std::env::var_os(HOME_ENV).map(PathBuf::from), exe)
    })
    .as_ref()
    .map(PathBuf::as_path)
    .map_err(Clone::clone)
}

/// `path` against the home when it is relative (and a home is found), else `path` as it is.
pub fn resolve(path: impl AsRef<Path>) -> PathBuf {
    let path = path.as_ref();
    match home() {
        Ok(home) if path.is_relative() => home.join(path),
        _ => path.to_path_buf(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_home_is_found_from_the_environment_the_executable_or_the_build() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path();
        let repo = root.join("repo");
        std::fs::create_dir_all(repo.join("models")).unwrap();
        std::fs::create_dir_all(repo.join("target/release")).unwrap();
        let prefix = root.join("prefix");
        std::fs::create_dir_all(prefix.join("bin")).unwrap();
        std::fs::create_dir_all(prefix.join("share/troupe/models")).unwrap();

        // the environment wins, and a wrong one is an error naming it
        let exe = Some(repo.join("target/release/troupe"));
        assert_eq!(
            find_home(Some(prefix.join("share/troupe")), exe.clone()).unwrap(),
            prefix.join("share/troupe")
        );
        let e = find_home(Some(root.to_path_buf()), exe.clone()).unwrap_err();
        assert!(e.to_string().contains("holds no `models/`"), "{e}");
        // a build in the repository finds the repository
        assert_eq!(find_home(None, exe).unwrap(), repo);
        // an installation finds its share folder
        let installed = find_home(None, Some(prefix.join("bin/troupe"))).unwrap();
        assert_eq!(
            installed.canonicalize().unwrap(),
            prefix.join("share/troupe")
        );
    }
}
