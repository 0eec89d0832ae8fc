//! Text from outside (a serial number from the socket, a reason in the
//! store) as it may reach a terminal. A leaf: it imports nothing from the
//! crate, so the result schema can use it without the CLI.

/// `s` as it may reach a terminal: control characters (ANSI escapes, bells,
/// carriage returns) shown escaped, never obeyed. For anything that came
/// from outside: a serial number from the socket, a reason in the store.
pub fn printable(s: &str) -> std::borrow::Cow<'_, str> {
    if !s.chars().any(char::is_control) {
        return std::borrow::Cow::Borrowed(s);
    }
    std::borrow::Cow::Owned(
        s.chars().map(|c| if c.is_control() { c.escape_default().to_string() } else { c.to_string() }).collect(),
    )
}

/// [`printable`] for text of several lines: newlines kept.
pub fn printable_text(s: &str) -> String {
    s.split('\n').map(printable).collect::<Vec<_>>().join("\n")
}

#[cfg(test)]
mod tests {
    #[test]
    fn control_characters_are_shown_not_obeyed() {
        assert_eq!(super::printable("SN1"), "SN1");
        assert_eq!(super::printable("a\u{1b}[2Jb\r"), "a\\u{1b}[2Jb\\r");
        assert_eq!(super::printable_text("x\u{7}\ny"), "x\\u{7}\ny");
    }
}
