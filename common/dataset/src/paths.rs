//! File names read from a CSV, kept inside the CSV's folder.

use std::path::{Component, Path, PathBuf};

/// Whether file names listed in a CSV (photos, map tiles) may point outside its folder.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PathPolicy {
    /// Only files inside the folder: no absolute names, no `..`, no symlink leading out.
    #[default]
    Confined,
    /// Any path (`--allow-outside-paths`), for CSVs from a trusted source.
    Anywhere,
}

/// `dir/name` for a file name read from a CSV; under [`PathPolicy::Confined`] refused, with
/// why, when `name` is absolute, has a `..` component or resolves through a symlink to a file
/// outside `dir`. A CSV is data: it must not make a process read whatever file it names.
/// A file that does not exist passes, to fail at its read like any missing file.
pub fn listed_path(dir: &Path, name: &str, policy: PathPolicy) -> Result<PathBuf, String> {
    let path = dir.join(name);
    if policy == PathPolicy::Anywhere {
        return Ok(path);
    }
    if !Path::new(name)
        .components()
        .all(|c| matches!(c, Component::Normal(_) | Component::CurDir))
    {
        return Err(format!(
            "{name:?} is absolute or has a '..' component: files must be inside {}",
            dir.display()
        ));
    }
    let root = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    if let (Ok(real), Ok(root)) = (path.canonicalize(), root.canonicalize()) {
        if !real.starts_with(&root) {
            return Err(format!(
                "{name:?} resolves to {}, outside {}",
                real.display(),
                root.display()
            ));
        }
    }
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn listed_paths_stay_in_their_folder() {
        let root = std::env::temp_dir().join(format!("wildfix-listed-{}", std::process::id()));
        let dir = root.join("images");
        std::fs::create_dir_all(dir.join("sub")).unwrap();
        std::fs::write(root.join("secret.jpg"), b"x").unwrap();
        std::fs::write(dir.join("sub/a.jpg"), b"x").unwrap();
        let confined = |name: &str| listed_path(&dir, name, PathPolicy::Confined);
        assert_eq!(confined("sub/a.jpg"), Ok(dir.join("sub/a.jpg")));
        assert_eq!(confined("./missing.jpg"), Ok(dir.join("./missing.jpg")));
        for bad in ["../secret.jpg", "sub/../../secret.jpg", "/etc/passwd"] {
            let why = confined(bad).unwrap_err();
            assert!(why.contains("absolute or has a '..'"), "{bad}: {why}");
        }
        #[cfg(unix)]
        {
            std::os::unix::fs::symlink(root.join("secret.jpg"), dir.join("link.jpg")).unwrap();
            std::os::unix::fs::symlink(dir.join("sub/a.jpg"), dir.join("inside.jpg")).unwrap();
            let why = confined("link.jpg").unwrap_err();
            assert!(why.contains("outside"), "{why}");
            assert!(
                confined("inside.jpg").is_ok(),
                "a symlink within the folder is fine"
            );
            assert!(listed_path(&dir, "link.jpg", PathPolicy::Anywhere).is_ok());
        }
        assert_eq!(
            listed_path(&dir, "../secret.jpg", PathPolicy::Anywhere),
            Ok(dir.join("../secret.jpg"))
        );
        std::fs::remove_dir_all(&root).unwrap();
    }
}
