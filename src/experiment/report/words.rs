//! Small helpers for the report's prose: lists read as sentences, counts, distinct values,
//! our variant names as the paper writes them.

use crate::experiment::plan::EXPERT;

/// `1 episode`, `2 episodes`.
pub(crate) fn count(n: usize, noun: &str) -> String {
    if n == 1 { format!("1 {noun}") } else { format!("{n} {noun}s") }
}

/// `a`, `a and b`, `a, b and c`: a list as a sentence names it.
pub(crate) fn prose_list(items: &[String]) -> String {
    match items {
        [] => String::new(),
        [one] => one.clone(),
        [init @ .., last] => format!("{} and {last}", init.join(", ")),
    }
}

/// `items` in their first order, each once.
pub(crate) fn unique<T: PartialEq>(items: impl IntoIterator<Item = T>) -> Vec<T> {
    let mut v = vec![];
    for x in items {
        if !v.contains(&x) {
            v.push(x);
        }
    }
    v
}

/// Our variant name as the paper's tables write it.
pub fn paper_name(model: &str) -> String {
    match model {
        "rgb" => "RGB".into(),
        "d" => "D".into(),
        "d-fine" => "D (unrounded depth)".into(),
        "ss" => "SS".into(),
        "ef" => "EF".into(),
        "mf" => "MF".into(),
        "lf" => "LF".into(),
        "est-d" => "estD".into(),
        "est-ef" => "estEF".into(),
        EXPERT => "Expert".into(),
        other => other.to_string(),
    }
}
