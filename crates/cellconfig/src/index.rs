//! Where each key of a parsed TOML document sits in its text: the dotted
//! path of every key and array element with the byte spans of the key and of
//! the value, so that any error (a parse error's span, or a check on a key
//! found by its path) is reported with a line and a key.

use std::ops::Range;

use toml::Spanned;
use toml::de::{DeTable, DeValue};

/// One key (or array element) of the document.
#[derive(Debug, Clone)]
pub(crate) struct Entry {
    /// Dotted path: `server.listen`, `robot[0].address`; the root is `""`.
    pub path: String,
    /// The key's span (none for array elements and the root).
    pub key: Option<Range<usize>>,
    /// The value's span (for a `[table]`, its header).
    pub value: Range<usize>,
}

/// Every key of a document, in document order of the tree walk.
#[derive(Debug, Clone, Default)]
pub(crate) struct KeyIndex {
    entries: Vec<Entry>,
}

/// The 1-based line of byte `offset` in `text` (offsets past the end count
/// as the last line).
pub(crate) fn line_of(text: &str, offset: usize) -> usize {
    let end = offset.min(text.len());
    text.as_bytes()
        .get(..end)
        .map(|b| b.iter().filter(|&&c| c == b'\n').count() + 1)
        .unwrap_or(1)
}

/// A key as it is written in a dotted path: bare when it can be, quoted
/// otherwise.
pub(crate) fn key_text(key: &str) -> String {
    let bare = !key.is_empty()
        && key
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    if bare {
        key.to_owned()
    } else {
        format!("{key:?}")
    }
}

/// `parent.key`, or `key` at the root.
pub(crate) fn join(parent: &str, key: &str) -> String {
    if parent.is_empty() {
        key.to_owned()
    } else {
        format!("{parent}.{key}")
    }
}

fn contains(outer: &Range<usize>, inner: &Range<usize>) -> bool {
    outer.start <= inner.start && inner.end <= outer.end
}

impl KeyIndex {
    /// The index of a parsed document.
    pub fn build(root: &Spanned<DeTable<'_>>) -> KeyIndex {
        let mut index = KeyIndex::default();
        index.entries.push(Entry {
            path: String::new(),
            key: None,
            value: root.span(),
        });
        index.walk_table(root.get_ref(), "");
        index
    }

    fn walk_table(&mut self, table: &DeTable<'_>, path: &str) {
        for (k, v) in table.iter() {
            let p = join(path, &key_text(k.get_ref()));
            self.entries.push(Entry {
                path: p.clone(),
                key: Some(k.span()),
                value: v.span(),
            });
            self.walk_value(v.get_ref(), &p);
        }
    }

    fn walk_value(&mut self, value: &DeValue<'_>, path: &str) {
        match value {
            DeValue::Table(t) => self.walk_table(t, path),
            DeValue::Array(a) => {
                for (i, item) in a.iter().enumerate() {
                    let p = format!("{path}[{i}]");
                    self.entries.push(Entry {
                        path: p.clone(),
                        key: None,
                        value: item.span(),
                    });
                    self.walk_value(item.get_ref(), &p);
                }
            }
            _ => {}
        }
    }

    /// Every key path of the document.
    pub fn paths(&self) -> impl Iterator<Item = &str> {
        self.entries.iter().map(|e| e.path.as_str())
    }

    /// The entry of `path`, if the document has it.
    pub fn get(&self, path: &str) -> Option<&Entry> {
        self.entries.iter().find(|e| e.path == path)
    }

    /// The line of `path`'s key (or of its value, for an array element);
    /// for a key the document lacks, the line of its nearest ancestor that
    /// it has (1 for the root).
    pub fn line(&self, text: &str, path: &str) -> usize {
        let mut p = path;
        loop {
            if let Some(e) = self.get(p) {
                let at = e.key.as_ref().map_or(e.value.start, |k| k.start);
                return line_of(text, at);
            }
            match p.rfind(['.', '[']) {
                Some(i) => p = &p[..i],
                None => return 1,
            }
        }
    }

    /// The innermost entry whose key or value spans `span`.
    pub fn at(&self, span: &Range<usize>) -> Option<&Entry> {
        self.entries
            .iter()
            .enumerate()
            .filter_map(|(i, e)| {
                let sizes = [Some(&e.value), e.key.as_ref()]
                    .into_iter()
                    .flatten()
                    .filter(|r| contains(r, span))
                    .map(|r| r.len())
                    .min();
                sizes.map(|s| (s, std::cmp::Reverse(i), e))
            })
            // On a tie the later entry is the deeper one (an array of
            // tables and its first element share the header's span).
            .min_by_key(|(s, i, _)| (*s, *i))
            .map(|(_, _, e)| e)
    }
}

/// A best guess at the key of the line holding byte `offset`, from the text
/// alone (for syntax errors, where the document did not parse): the
/// enclosing `[table]` header's name, joined with what precedes `=` on that
/// line; `(top level)` before any header and key.
pub(crate) fn key_near(text: &str, offset: usize) -> String {
    let mut end = offset.min(text.len());
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    let before = text.get(..end).unwrap_or("");
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let line_end = text
        .get(line_start..)
        .and_then(|t| t.find('\n'))
        .map_or(text.len(), |i| line_start + i);
    let line = text.get(line_start..line_end).unwrap_or("");
    let header_name = |l: &str| -> Option<String> {
        let t = l.trim();
        let t = t.split('#').next().unwrap_or("").trim();
        let inner = t.strip_prefix('[')?;
        let inner = inner.trim_start_matches('[');
        let name = inner.split(']').next().unwrap_or("").trim();
        (!name.is_empty()).then(|| name.to_owned())
    };
    if let Some(name) = header_name(line) {
        return name;
    }
    let table = text
        .get(..line_start)
        .unwrap_or("")
        .lines()
        .rev()
        .find_map(header_name)
        .unwrap_or_default();
    let key = line
        .split_once('=')
        .map(|(k, _)| k.trim())
        .filter(|k| !k.is_empty() && !k.starts_with('#'));
    match key {
        Some(k) => join(&table, k),
        None if table.is_empty() => "(top level)".to_owned(),
        None => table,
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    const DOC: &str = "top = 1\n[a]\nb = 2\n\"odd key\" = 3\n[[r]]\nx = [1,\n 2]\n[[r]]\nx = 4\n";

    #[test]
    fn paths_and_lines() {
        let root = DeTable::parse(DOC).unwrap();
        let ix = KeyIndex::build(&root);
        assert_eq!(ix.line(DOC, "top"), 1);
        assert_eq!(ix.line(DOC, "a"), 2);
        assert_eq!(ix.line(DOC, "a.b"), 3);
        assert_eq!(ix.line(DOC, "a.\"odd key\""), 4);
        assert_eq!(ix.line(DOC, "r[0]"), 5);
        assert_eq!(ix.line(DOC, "r[0].x"), 6);
        assert_eq!(ix.line(DOC, "r[0].x[1]"), 7);
        assert_eq!(ix.line(DOC, "r[1].x"), 9);
        // Missing keys fall back to their nearest ancestor.
        assert_eq!(ix.line(DOC, "r[1].nope"), 8);
        assert_eq!(ix.line(DOC, "a.b.c"), 3);
        assert_eq!(ix.line(DOC, "absent"), 1);
    }

    #[test]
    fn innermost_entry_of_a_span() {
        let root = DeTable::parse(DOC).unwrap();
        let ix = KeyIndex::build(&root);
        let b = DOC.find("b = 2").unwrap();
        assert_eq!(ix.at(&(b..b + 1)).unwrap().path, "a.b");
        let two = DOC.find(" 2]").unwrap() + 1;
        assert_eq!(ix.at(&(two..two + 1)).unwrap().path, "r[0].x[1]");
        assert_eq!(ix.at(&(0..0)).unwrap().path, "");
    }

    #[test]
    fn key_near_guesses_from_text() {
        let text = "x = 1\n[server]\nlisten = \"oops\n[[robot]]\n";
        assert_eq!(key_near(text, 0), "x");
        assert_eq!(
            key_near(text, text.find("listen").unwrap() + 3),
            "server.listen"
        );
        assert_eq!(key_near(text, text.find("[[robot").unwrap()), "robot");
        assert_eq!(key_near("garbage", 3), "(top level)");
        assert_eq!(key_near("[t]\ngarbage", 6), "t");
        assert_eq!(key_near("", 10), "(top level)");
    }

    #[test]
    fn line_of_counts_newlines() {
        assert_eq!(line_of("a\nb\nc", 0), 1);
        assert_eq!(line_of("a\nb\nc", 2), 2);
        assert_eq!(line_of("a\nb\nc", 100), 3);
    }
}
