//! A job's fingerprint: FNV-1a ([`crate::fnv`]) over its parts, in hex.
//! Every shard computes it on its own, possibly with another build of the
//! tool, so it must be the same everywhere.
use crate::fnv::Fnv1a;

/// The fingerprint of `parts` in order (each part's length is hashed too,
/// so that `["ab", "c"]` and `["a", "bc"]` differ).
pub fn fingerprint<'a>(parts: impl IntoIterator<Item = &'a [u8]>) -> String {
    let mut hash = Fnv1a::default();
    for part in parts {
        hash.update(&(part.len() as u64).to_le_bytes());
        hash.update(part);
    }
    format!("{:016x}", hash.finish())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stable_and_length_aware() {
        assert_eq!(fingerprint([]), "cbf29ce484222325", "FNV-1a's offset basis");
        let a = fingerprint(["ab".as_bytes(), b"c"]);
        assert_ne!(a, fingerprint(["a".as_bytes(), b"bc"]));
        assert_eq!(a, fingerprint(["ab".as_bytes(), b"c"]));
        // FNV-1a of the 8 length bytes of an empty part: a fixed value, so
        // that a change of the function shows.
        assert_eq!(fingerprint(["".as_bytes()]), "a8c7f832281a39c5");
    }
}
