//! A take's attributes (tags, content hash, idempotency key) and the rules for tags, keys and
//! new take names.

use serde::{Deserialize, Serialize};

/// Longest tag, in bytes (tags are ASCII: [`tag_problem`]).
pub const MAX_TAG_BYTES: usize = 64;

/// Most tags one take carries.
pub const MAX_TAGS_PER_TAKE: usize = 32;

/// Most tags one filter names (a take must carry all of them).
pub const MAX_TAG_FILTERS: usize = 8;

/// Longest idempotency key, in bytes (same charset as tags, without `/`).
pub const MAX_IDEMPOTENCY_KEY_BYTES: usize = 128;

/// What a take carries besides its capture, under its `A` key (JSON, so that a field added
/// later defaults in older records). Takes stored before schema 5 have none: all defaults.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TakeAttrs {
    /// Free-form tags, sorted and unique ([`normalise_tags`]); indexed under `L`.
    #[serde(default)]
    pub tags: Vec<String>,
    /// SHA-256 of the uploaded bytes, hex (as `mocapdb::original` defines it: of the file for a
    /// one-part upload); `None` for takes stored before it was kept.
    #[serde(default)]
    pub sha256: Option<String>,
    /// The `Idempotency-Key` the upload carried; indexed under `Y` while the take lives.
    #[serde(default)]
    pub idempotency_key: Option<String>,
}

/// Why `tag` is not a tag, or `None`: 1 to [`MAX_TAG_BYTES`] bytes of ASCII letters, digits and
/// `_ - . : /` (case kept). No comma (uploads list tags comma-separated) and no 0x00 (the tag
/// index's separator).
pub fn tag_problem(tag: &str) -> Option<String> {
    if tag.is_empty() || tag.len() > MAX_TAG_BYTES {
        return Some(format!("tag {tag:?}: a tag is 1 to {MAX_TAG_BYTES} bytes"));
    }
    if !tag
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b"_-.:/".contains(&b))
    {
        return Some(format!(
            "tag {tag:?}: a tag holds ASCII letters, digits and _ - . : / only"
        ));
    }
    None
}

/// Longest take name a write may give, in bytes.
pub const MAX_TAKE_NAME_BYTES: usize = 256;

/// Why `name` may not name a new take, or `None`: 1 to [`MAX_TAKE_NAME_BYTES`] bytes, no
/// control character (NUL, newline...), no `/` or `\`, and not `.` or `..`, so that a name is
/// one path segment wherever it becomes a file (an export, a backup, a download's name) and
/// prints as what it is. Names stored before the rule keep working: takes are read and
/// deleted by id.
pub fn take_name_problem(name: &str) -> Option<String> {
    if name.is_empty() || name.len() > MAX_TAKE_NAME_BYTES {
        return Some(format!(
            "take name {name:?}: a name is 1 to {MAX_TAKE_NAME_BYTES} bytes; this one has {}",
            name.len()
        ));
    }
    if let Some(c) = name.chars().find(|c| c.is_control()) {
        return Some(format!(
            "take name {name:?}: {c:?} is a control character; a name holds none"
        ));
    }
    if let Some(c) = name.chars().find(|c| matches!(c, '/' | '\\')) {
        return Some(format!(
            "take name {name:?}: {c:?} is not allowed (a name is one path segment: no '/' or '\\')"
        ));
    }
    if name == "." || name == ".." {
        return Some(format!("take name {name:?}: a name is not \".\" or \"..\""));
    }
    None
}

/// Why `key` is not an idempotency key, or `None`: 1 to [`MAX_IDEMPOTENCY_KEY_BYTES`] bytes of
/// ASCII letters, digits and `_ - . :` (a UUID is one).
pub fn idempotency_key_problem(key: &str) -> Option<String> {
    if key.is_empty() || key.len() > MAX_IDEMPOTENCY_KEY_BYTES {
        return Some(format!(
            "Idempotency-Key: 1 to {MAX_IDEMPOTENCY_KEY_BYTES} bytes"
        ));
    }
    if !key
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b"_-.:".contains(&b))
    {
        return Some("Idempotency-Key: ASCII letters, digits and _ - . : only".into());
    }
    None
}

/// `tags` checked ([`tag_problem`]), sorted and deduplicated, at most [`MAX_TAGS_PER_TAKE`].
pub fn normalise_tags(
    tags: impl IntoIterator<Item = String>,
) -> std::result::Result<Vec<String>, String> {
    let mut out = Vec::new();
    for t in tags {
        if let Some(p) = tag_problem(&t) {
            return Err(p);
        }
        out.push(t);
    }
    out.sort_unstable();
    out.dedup();
    if out.len() > MAX_TAGS_PER_TAKE {
        return Err(format!(
            "{} tags: a take carries at most {MAX_TAGS_PER_TAKE}",
            out.len()
        ));
    }
    Ok(out)
}

/// Which takes a listing or a search is about: all of `tags` (at most [`MAX_TAG_FILTERS`]) and
/// a name starting with `name_prefix`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TakeFilter {
    /// Every one of these tags (none: any take).
    pub tags: Vec<String>,
    /// A prefix the take's name starts with (`None` or empty: any name).
    pub name_prefix: Option<String>,
}

impl TakeFilter {
    /// The filter lets every take through.
    pub fn is_empty(&self) -> bool {
        self.tags.is_empty() && self.name_prefix.as_deref().is_none_or(str::is_empty)
    }
}

#[cfg(test)]
mod name_tests {
    use super::*;

    #[test]
    fn take_names_are_one_printable_path_segment() {
        for ok in [
            "walk",
            "07_12",
            "a.b",
            "a..b",
            "Gang Nam Style",
            "ダンス",
            "...x",
        ] {
            assert_eq!(take_name_problem(ok), None, "{ok}");
        }
        for (bad, rule) in [
            ("", "1 to 256 bytes"),
            ("a\0b", "control character"),
            ("a\nb", "control character"),
            ("../../x", "'/'"),
            ("a/b", "'/'"),
            ("a\\b", "'\\\\'"),
            ("..", "not \".\" or \"..\""),
            (".", "not \".\" or \"..\""),
        ] {
            let p = take_name_problem(bad).unwrap_or_else(|| panic!("{bad:?} passed"));
            assert!(p.contains(rule), "{bad:?}: {p}");
        }
        assert!(take_name_problem(&"x".repeat(MAX_TAKE_NAME_BYTES)).is_none());
        assert!(take_name_problem(&"x".repeat(MAX_TAKE_NAME_BYTES + 1)).is_some());
    }
}
