//! Pairs from a text file in hloc's format: one `name1 name2` pair a line.
//!
//! Blank lines and lines starting with `#` are skipped. Names are image
//! names as the collection (the COLMAP database) knows them.

use std::collections::HashMap;
use std::path::Path;

use super::{canonical, ImagePair, PairsError};

/// Reads the pairs file at `path`; `names[k]` is the name of image `k`.
pub fn pairs_from_file(path: &Path, names: &[String]) -> Result<Vec<ImagePair>, PairsError> {
    let text = std::fs::read_to_string(path).map_err(|source| PairsError::Read { path: path.to_path_buf(), source })?;
    parse_pairs(&text, path, names)
}

/// Parses the text of a pairs file; `path` only names it in errors.
pub fn parse_pairs(text: &str, path: &Path, names: &[String]) -> Result<Vec<ImagePair>, PairsError> {
    let index: HashMap<&str, usize> = names.iter().enumerate().map(|(k, n)| (n.as_str(), k)).collect();
    let lookup = |name: &str, line: usize| {
        index.get(name).copied().ok_or_else(|| PairsError::UnknownImage { path: path.to_path_buf(), line, name: name.to_string() })
    };
    let mut pairs = Vec::new();
    for (k, content) in text.lines().enumerate() {
        let line = k + 1;
        let trimmed = content.trim();
        if trimmed.is_empty() || trimmed.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = trimmed.split_whitespace().collect();
        let [a, b] = fields[..] else {
            return Err(PairsError::Malformed { path: path.to_path_buf(), line, content: content.to_string() });
        };
        pairs.push((lookup(a, line)?, lookup(b, line)?));
    }
    Ok(canonical(pairs))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names() -> Vec<String> {
        ["a.jpg", "b.jpg", "c.jpg"].map(String::from).to_vec()
    }

    #[test]
    fn parses_canonical_pairs_and_skips_comments() {
        let text = "# pairs\nb.jpg a.jpg\n\na.jpg  b.jpg\nc.jpg\ta.jpg\nc.jpg c.jpg\n";
        let pairs = parse_pairs(text, Path::new("p.txt"), &names()).unwrap();
        assert_eq!(pairs, vec![(0, 1), (0, 2)]);
    }

    #[test]
    fn errors_name_the_file_and_the_line() {
        let malformed = parse_pairs("a.jpg b.jpg\na.jpg\n", Path::new("p.txt"), &names()).unwrap_err();
        assert!(matches!(malformed, PairsError::Malformed { line: 2, .. }));
        assert_eq!(malformed.to_string(), "pairs file p.txt, line 2: expected `name1 name2`, found `a.jpg`");
        let three = parse_pairs("a.jpg b.jpg c.jpg\n", Path::new("p.txt"), &names()).unwrap_err();
        assert!(matches!(three, PairsError::Malformed { line: 1, .. }));
        let unknown = parse_pairs("\n\na.jpg d.jpg\n", Path::new("p.txt"), &names()).unwrap_err();
        assert_eq!(unknown.to_string(), "pairs file p.txt, line 3: unknown image `d.jpg`");
    }
}
