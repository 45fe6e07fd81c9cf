//! Which files of `--image-path` make up the collection, and their COLMAP
//! names: COLMAP's `ImageReader` walks the folder recursively and names each
//! image by its path relative to the folder, with `/` separators.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use walkdir::WalkDir;

use super::error::{ExtractError, Result};
use super::outcome::Unusable;
use crate::colmap::{image_name, ColmapError};

/// Extensions (any case) of the files taken as images.
pub const IMAGE_EXTENSIONS: [&str; 7] = ["jpg", "jpeg", "png", "tif", "tiff", "bmp", "webp"];

/// One image file of the collection.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ImageFile {
    pub path: PathBuf,
    /// COLMAP's image name: relative to the image folder, `/` separators.
    pub name: String,
}

/// The images of a collection in name order, and the files that cannot be
/// images of it (each with the reason).
#[derive(Debug, Default)]
pub struct FoundImages {
    pub images: Vec<ImageFile>,
    pub unusable: Vec<Unusable>,
}

/// Find the images under `root`, or only those named in `image_list` (a
/// text file of image names, one a line, as COLMAP's `--image_list_path`).
pub fn collect_images(root: &Path, image_list: Option<&Path>) -> Result<FoundImages> {
    check_folder(root)?;
    let mut collection = FoundImages::default();
    let mut by_name = BTreeMap::new();
    let mut add = |path: PathBuf, collection: &mut FoundImages| match image_name(root, &path) {
        Ok(name) => {
            by_name.insert(name.clone(), ImageFile { path, name });
        }
        Err(ColmapError::Invalid { reason, .. }) => collection.unusable.push(Unusable::new(path, reason)),
        Err(e) => collection.unusable.push(Unusable::new(path, e.to_string())),
    };
    match image_list {
        None => walk(root, &mut collection, &mut add),
        Some(list) => listed(root, list, &mut collection, &mut add)?,
    }
    collection.images = by_name.into_values().collect();
    Ok(collection)
}

/// `root` must be an existing folder (checked before anything is written).
pub fn check_folder(root: &Path) -> Result<()> {
    let failed = |reason: String| ExtractError::ImageFolder { path: root.to_path_buf(), reason };
    match std::fs::metadata(root) {
        Ok(meta) if meta.is_dir() => Ok(()),
        Ok(_) => Err(failed("is not a folder".into())),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Err(failed("does not exist".into())),
        Err(e) => Err(failed(e.to_string())),
    }
}

/// Every file with an image extension under `root`, following links.
fn walk(root: &Path, collection: &mut FoundImages, add: &mut impl FnMut(PathBuf, &mut FoundImages)) {
    for entry in WalkDir::new(root).follow_links(true) {
        match entry {
            Ok(entry) if entry.file_type().is_file() && has_image_extension(entry.path()) => add(entry.into_path(), collection),
            Ok(_) => {}
            Err(e) => {
                let path = e.path().unwrap_or(root).to_path_buf();
                let reason = e.io_error().map_or_else(|| e.to_string(), |io| io.to_string());
                collection.unusable.push(Unusable::new(path, format!("cannot be listed: {reason}")));
            }
        }
    }
}

/// The files named in the list (whatever their extension, as COLMAP).
fn listed(root: &Path, list: &Path, collection: &mut FoundImages, add: &mut impl FnMut(PathBuf, &mut FoundImages)) -> Result<()> {
    let text = std::fs::read_to_string(list).map_err(|source| ExtractError::ImageList { path: list.to_path_buf(), source })?;
    for name in text.lines().map(str::trim).filter(|l| !l.is_empty()) {
        let path = root.join(name);
        if path.is_file() {
            add(path, collection);
        } else {
            collection.unusable.push(Unusable::new(path, format!("listed in {} but not found", list.display())));
        }
    }
    Ok(())
}

/// Whether `path` ends in one of [`IMAGE_EXTENSIONS`], in any case.
pub fn has_image_extension(path: &Path) -> bool {
    path.extension().and_then(|e| e.to_str()).is_some_and(|e| IMAGE_EXTENSIONS.iter().any(|known| known.eq_ignore_ascii_case(e)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn extensions_in_any_case() {
        for name in ["a.jpg", "b.JPG", "c.Jpeg", "d.png", "e.TIF", "f.tiff", "g.bmp", "h.WebP"] {
            assert!(has_image_extension(Path::new(name)), "{name}");
        }
        for name in ["a.txt", "b", "c.jpg.db", "d.gif"] {
            assert!(!has_image_extension(Path::new(name)), "{name}");
        }
    }

    #[test]
    fn names_are_relative_with_slashes_in_order() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(dir.path().join("b/c")).unwrap();
        for f in ["z.jpg", "b/c/x.PNG", "b/a.webp", "notes.txt"] {
            std::fs::write(dir.path().join(f), b"").unwrap();
        }
        let collection = collect_images(dir.path(), None).unwrap();
        let names: Vec<&str> = collection.images.iter().map(|i| i.name.as_str()).collect();
        assert_eq!(names, ["b/a.webp", "b/c/x.PNG", "z.jpg"]);
        std::fs::write(dir.path().join("list.txt"), "z.jpg\n\nb/a.webp\nmissing.jpg\n").unwrap();
        let listed = collect_images(dir.path(), Some(&dir.path().join("list.txt"))).unwrap();
        let names: Vec<&str> = listed.images.iter().map(|i| i.name.as_str()).collect();
        assert_eq!(names, ["b/a.webp", "z.jpg"]);
        assert_eq!(listed.unusable.len(), 1);
        assert!(listed.unusable[0].reason.contains("not found"));
    }

    #[test]
    fn missing_folder_is_an_error() {
        let err = collect_images(Path::new("/no/such/folder"), None).unwrap_err();
        assert!(err.to_string().contains("does not exist"), "{err}");
    }
}
