//! A job's fingerprint: 64-bit FNV-1a over its parts, in hex. Every shard
//! computes it on its own, possibly with another build of the tool, so it
//! must not depend on the standard library's (unspecified) hasher.
const OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const PRIME: u64 = 0x0000_0100_0000_01b3;

/// The fingerprint of `parts` in order (each part's length is hashed too,
/// so that `["ab", "c"]` and `["a", "bc"]` differ).
pub fn fingerprint<'a>(parts: impl IntoIterator<Item = &'a [u8]>) -> String {
    let mut hash = OFFSET;
    let mut eat = |bytes: &[u8]| {
        for &b in bytes {
            hash = (hash ^ u64::from(b)).wrapping_mul(PRIME);
        }
    };
    for part in parts {
        eat(&(part.len() as u64).to_le_bytes());
        eat(part);
    }
    format!("{hash:016x}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stable_and_length_aware() {
        assert_eq!(fingerprint([]), format!("{OFFSET:016x}"));
        let a = fingerprint(["ab".as_bytes(), b"c"]);
        assert_ne!(a, fingerprint(["a".as_bytes(), b"bc"]));
        assert_eq!(a, fingerprint(["ab".as_bytes(), b"c"]));
        // FNV-1a of the 8 length bytes of an empty part: a fixed value, so
        // that a change of the function shows.
        assert_eq!(fingerprint(["".as_bytes()]), "a8c7f832281a39c5");
    }
}
