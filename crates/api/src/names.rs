//! The environment-name rule: 1 to 64 of `[A-Za-z0-9_.-]`, not `.` or `..` (which a URL
//! path cannot carry as a segment).

/// The longest environment name.
pub const MAX_NAME_LEN: usize = 64;

/// A name that breaks the rule.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid environment name {0:?}: use 1 to 64 of A-Z a-z 0-9 _ . -, not . or ..")]
pub struct InvalidName(pub String);

/// Checks the naming rule: 1 to [`MAX_NAME_LEN`] of `[A-Za-z0-9_.-]`, not `.` or `..`.
pub fn validate_name(name: &str) -> Result<(), InvalidName> {
    let ok = !name.is_empty()
        && name != "."
        && name != ".."
        && name.len() <= MAX_NAME_LEN
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'.' | b'-'));
    if ok {
        Ok(())
    } else {
        Err(InvalidName(name.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rule() {
        for good in ["paper", "a", "A-b_c.9", "...", ".a", &"x".repeat(64)] {
            assert!(validate_name(good).is_ok(), "{good}");
        }
        for bad in ["", ".", "..", "a b", "a/b", "é", &"x".repeat(65), "a%2Fb"] {
            assert_eq!(validate_name(bad), Err(InvalidName(bad.to_string())));
        }
    }
}
