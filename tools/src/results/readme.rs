//! Generated blocks of a markdown file: a table or a plot between two HTML comments, each
//! alone on its line (leading and trailing spaces aside) and outside fenced code blocks:
//!
//! ```text
//! <!-- results table: LABEL=DIR,DIR,... [LABEL=DIR,... ...] -->
//! | group | run | ... |            (the output of `stride results table ARGS`, and an
//!                                    empty line)
//! <!-- /results -->
//!
//! <!-- results plot: DIR [DIR ...] --out DIR   (or --group LABEL=DIR,... --out DIR) -->
//! ![what the plot shows](DIR/return.png)      (written by hand: the image it embeds)
//! <!-- /results -->
//! ```
//!
//! ARGS are the command's arguments split at whitespace (no quoting; paths without spaces),
//! with relative paths taken from the markdown file's directory. `stride results readme`
//! replaces each table block's lines with the table and reruns each plot block's `stride
//! plot`, leaving its lines as they are. A marker inside a block, a block that is not
//! closed, a closing marker without a block, an unknown `results` kind and empty ARGS are
//! errors naming the line.

use std::path::Path;

use super::ResultsError;

/// The closing marker of every block.
pub const END_MARKER: &str = "<!-- /results -->";

/// What a block holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BlockKind {
    /// `<!-- results table: ARGS -->`: the output of `stride results table ARGS`.
    Table,
    /// `<!-- results plot: ARGS -->`: markdown embedding what `stride plot ARGS` writes.
    Plot,
}

impl BlockKind {
    /// The marker's word: `table` or `plot`.
    pub fn word(self) -> &'static str {
        match self {
            Self::Table => "table",
            Self::Plot => "plot",
        }
    }
}

/// One block of a markdown file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Block {
    /// What it holds.
    pub kind: BlockKind,
    /// The arguments in its opening marker, trimmed.
    pub args: String,
    /// Line number of the opening marker, from 1.
    pub line: usize,
    /// The lines between the markers, each with its line ending.
    pub content: String,
    /// Index (from 0) of the first content line and of the closing marker's line.
    lines: (usize, usize),
}

/// What a line is for the block scanner.
enum Marker {
    Open(BlockKind, String),
    Close,
    Unknown(String),
}

fn marker(line: &str) -> Option<Marker> {
    let t = line.trim();
    if t == END_MARKER {
        return Some(Marker::Close);
    }
    let inner = t.strip_prefix("<!--")?.strip_suffix("-->")?.trim();
    let rest = inner.strip_prefix("results")?;
    if !(rest.is_empty() || rest.starts_with(char::is_whitespace)) {
        return None;
    }
    for kind in [BlockKind::Table, BlockKind::Plot] {
        if let Some(args) = rest
            .trim_start()
            .strip_prefix(kind.word())
            .and_then(|a| a.strip_prefix(':'))
        {
            return Some(Marker::Open(kind, args.trim().to_string()));
        }
    }
    Some(Marker::Unknown(inner.to_string()))
}

/// The blocks of `text` (the file at `path`, for error messages), in order.
pub fn find_blocks(path: &Path, text: &str) -> Result<Vec<Block>, ResultsError> {
    let error = |line: usize, what: String| ResultsError::Marker {
        path: path.to_path_buf(),
        line,
        what,
    };
    let lines: Vec<&str> = text.split_inclusive('\n').collect();
    let mut blocks = Vec::new();
    let mut open: Option<(BlockKind, String, usize)> = None;
    let mut fence: Option<&str> = None;
    for (i, line) in lines.iter().enumerate() {
        let t = line.trim_start();
        if let Some(f) = fence {
            if t.starts_with(f) {
                fence = None;
            }
            continue;
        }
        if let Some(f) = ["```", "~~~"].into_iter().find(|f| t.starts_with(f)) {
            fence = Some(f);
            continue;
        }
        match (marker(line), &open) {
            (None, _) => {}
            (Some(Marker::Unknown(inner)), _) => {
                return Err(error(
                    i + 1,
                    format!(
                        "unknown results marker {inner:?}: a block opens with \
                         <!-- results table: ARGS --> or <!-- results plot: ARGS -->"
                    ),
                ));
            }
            (Some(Marker::Open(..)), Some((_, _, at))) => {
                return Err(error(
                    i + 1,
                    format!(
                        "a results block opens inside the one opened on line {}: close that \
                         with {END_MARKER} first",
                        at + 1
                    ),
                ));
            }
            (Some(Marker::Open(kind, args)), None) => {
                if args.is_empty() {
                    return Err(error(
                        i + 1,
                        format!("the results {} marker has no arguments", kind.word()),
                    ));
                }
                open = Some((kind, args, i));
            }
            (Some(Marker::Close), None) => {
                return Err(error(
                    i + 1,
                    format!("{END_MARKER} without a results block to close"),
                ));
            }
            (Some(Marker::Close), Some((kind, args, at))) => {
                let (kind, at) = (*kind, *at);
                blocks.push(Block {
                    kind,
                    args: args.clone(),
                    line: at + 1,
                    content: lines[at + 1..i].concat(),
                    lines: (at + 1, i),
                });
                open = None;
            }
        }
    }
    match open {
        Some((kind, _, at)) => Err(error(
            at + 1,
            format!(
                "the results {} block is not closed with {END_MARKER}",
                kind.word()
            ),
        )),
        None => Ok(blocks),
    }
}

/// `text` with the content of `blocks[i]` (found in `text` by [`find_blocks`]) replaced by
/// `contents[i]`, which should end with a line ending.
pub fn replace_contents(text: &str, blocks: &[Block], contents: &[String]) -> String {
    let lines: Vec<&str> = text.split_inclusive('\n').collect();
    let mut out = String::with_capacity(text.len());
    let mut next = 0;
    for (block, content) in blocks.iter().zip(contents) {
        let (first, close) = block.lines;
        out.push_str(&lines[next..first].concat());
        out.push_str(content);
        next = close;
    }
    out.push_str(&lines[next..].concat());
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const DOC: &str = "# Results\n\n<!-- results table: a=x,y b=z -->\n| old |\n<!-- /results -->\n\
text\n```\n<!-- results table: not=a-block -->\n```\n  <!-- results plot: x --out o -->  \n\
![r](o/return.png)\n<!-- /results -->\n<!-- results table: e=q -->\n<!-- /results -->\nend\n";

    #[test]
    fn blocks_are_found_outside_fences_and_their_contents_replaced() {
        let path = Path::new("README.md");
        let blocks = find_blocks(path, DOC).expect("blocks");
        let found: Vec<(BlockKind, &str, usize, &str)> = blocks
            .iter()
            .map(|b| (b.kind, b.args.as_str(), b.line, b.content.as_str()))
            .collect();
        assert_eq!(
            found,
            [
                (BlockKind::Table, "a=x,y b=z", 3, "| old |\n"),
                (BlockKind::Plot, "x --out o", 10, "![r](o/return.png)\n"),
                (BlockKind::Table, "e=q", 13, ""),
            ]
        );
        let same: Vec<String> = blocks.iter().map(|b| b.content.clone()).collect();
        assert_eq!(replace_contents(DOC, &blocks, &same), DOC);
        let new = [
            "| new |\n|---|\n".to_string(),
            same[1].clone(),
            "| e |\n".to_string(),
        ];
        let replaced = replace_contents(DOC, &blocks, &new);
        assert!(
            replaced.contains("b=z -->\n| new |\n|---|\n<!-- /results -->\ntext\n"),
            "{replaced}"
        );
        assert!(
            replaced.contains("e=q -->\n| e |\n<!-- /results -->\nend\n"),
            "{replaced}"
        );
        // Replacing is idempotent: the new text has the same blocks with the new contents.
        let again = find_blocks(path, &replaced).expect("blocks");
        assert_eq!(again[0].content, new[0]);
        assert_eq!(again[2].line, 14);
        assert_eq!(replace_contents(&replaced, &again, &new), replaced);
    }

    #[test]
    fn malformed_markers_are_errors_naming_the_line() {
        for (text, line, needle) in [
            ("a\n<!-- results table: x=y -->\n| t |\n", 2, "not closed"),
            ("<!-- /results -->\n", 1, "without a results block"),
            (
                "<!-- results table: x=y -->\n<!-- results plot: p -->\n<!-- /results -->\n",
                2,
                "opens inside the one opened on line 1",
            ),
            (
                "\n\n<!-- results chart: x -->\n",
                3,
                "unknown results marker",
            ),
            (
                "<!-- results table: -->\n<!-- /results -->\n",
                1,
                "no arguments",
            ),
        ] {
            let err = find_blocks(Path::new("doc.md"), text).expect_err(text);
            let message = err.to_string();
            assert!(
                message.starts_with(&format!("doc.md:{line}: ")),
                "{message}"
            );
            assert!(message.contains(needle), "{message}");
        }
        // Other comments are not markers.
        assert!(find_blocks(Path::new("d.md"), "<!-- a note -->\n<!-- resultsless -->\n").is_ok());
    }
}
