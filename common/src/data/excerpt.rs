//! What an error may quote of a file's content: a short, sanitised excerpt (printable ASCII, capped), so that
//! a job pointed at a file that is not data (a token, a key) cannot have that file shown back in its error.

/// Longest excerpt quoted, in characters.
pub const EXCERPT_CHARS: usize = 60;

/// At most `max` characters of `text`: printable ASCII kept, anything else (control characters, non-ASCII)
/// shown as `?`, and `…` where it was cut.
pub fn excerpt(text: &str, max: usize) -> String {
    let mut out: String = text
        .chars()
        .take(max)
        .map(|c| {
            if c == ' ' || c.is_ascii_graphic() {
                c
            } else {
                '?'
            }
        })
        .collect();
    if text.chars().nth(max).is_some() {
        out.push('…');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn excerpts_are_printable_ascii_and_capped() {
        assert_eq!(excerpt("a/b 12 l", EXCERPT_CHARS), "a/b 12 l");
        assert_eq!(excerpt("tab\there\u{1b}[31m é", 60), "tab?here?[31m ?");
        let long = "x".repeat(100);
        let e = excerpt(&long, EXCERPT_CHARS);
        assert_eq!(e.chars().count(), EXCERPT_CHARS + 1);
        assert!(e.ends_with('…'));
        assert_eq!(excerpt("", 5), "");
    }
}
