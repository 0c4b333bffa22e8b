//! Monodepth2 split files: one sample per line, `<date>/<drive>_sync <frame_index> <side>`.
//!
//! The side is `l` or `r` (also `2` / `3`, Monodepth2's `side_map`); the frame index may be
//! zero-padded (`0000000069`, as in the eigen test list). Blank lines are ignored.
//!
//! A job may name any file as its split, so errors never quote a line of a file that has not shown itself
//! to be a split file: a bad line is named by file and number, with its reason, and only after a valid line
//! with a short sanitised excerpt of it.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::bounded_read::{read_text_bounded, MAX_SPLIT_BYTES};
use super::error::DataError;
use super::excerpt::{excerpt, EXCERPT_CHARS};
use super::sample::Side;

/// Which part of a dataset.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    Train,
    Val,
    Test,
}

impl Split {
    /// Monodepth2's file name for the split's list.
    pub fn file_name(self) -> &'static str {
        match self {
            Split::Train => "train_files.txt",
            Split::Val => "val_files.txt",
            Split::Test => "test_files.txt",
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }
}

/// One parsed split line.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct SplitLine {
    /// `<date>/<date>_drive_<NNNN>_sync`.
    pub folder: String,
    pub frame: usize,
    pub side: Side,
}

impl SplitLine {
    /// The recording date: the folder's first component.
    pub fn date(&self) -> &str {
        self.folder.split('/').next().unwrap_or(&self.folder)
    }

    /// The line as Monodepth2 writes it (unpadded frame index).
    pub fn to_line(&self) -> String {
        format!("{} {} {}", self.folder, self.frame, self.side.letter())
    }

    /// Parses one line; `Err` carries the reason, which names the field at fault but never quotes it.
    pub fn parse(line: &str) -> Result<Self, String> {
        let parts: Vec<&str> = line.split_whitespace().collect();
        if parts.len() != 3 {
            return Err(format!(
                "expected 3 fields \"<date>/<drive>_sync <frame> <l|r>\", found {}",
                parts.len()
            ));
        }
        let folder = parts[0].trim_end_matches('/').to_string();
        if !folder.contains('/') {
            return Err(
                "the folder (field 1) is not <date>/<drive>_sync (odometry splits are not supported)"
                    .to_string(),
            );
        }
        if folder.split('/').any(|c| c == ".." || c.is_empty()) {
            return Err("the folder (field 1) must be a plain relative path".to_string());
        }
        let frame = parts[1]
            .parse::<usize>()
            .map_err(|_| "the frame index (field 2) is not a non-negative integer".to_string())?;
        let side = match parts[2] {
            "l" | "2" => Side::Left,
            "r" | "3" => Side::Right,
            _ => return Err("the side (field 3) is not l, r, 2 or 3".to_string()),
        };
        Ok(Self {
            folder,
            frame,
            side,
        })
    }
}

/// Reads a split file (a regular UTF-8 file of at most [`MAX_SPLIT_BYTES`]). Every line must parse: a
/// malformed line is an error naming the file and the line number, since a split with garbage in it should
/// not be trained on.
pub fn read_split_file(path: &Path) -> Result<Vec<SplitLine>, DataError> {
    let text = read_text_bounded(path, MAX_SPLIT_BYTES, "a split file")?;
    parse_split(&text, path)
}

/// Parses split-file text; `path` names it in errors. A bad line is quoted (sanitised, capped) only when a
/// valid line came before it, i.e. when the file is a split file.
pub fn parse_split(text: &str, path: &Path) -> Result<Vec<SplitLine>, DataError> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let parsed = SplitLine::parse(line).map_err(|reason| DataError::SplitLine {
            path: path.to_path_buf(),
            line_no: i + 1,
            excerpt: (!out.is_empty()).then(|| excerpt(line.trim(), EXCERPT_CHARS)),
            reason,
        })?;
        out.push(parsed);
    }
    Ok(out)
}

/// Formats lines as a split file (one per line, trailing newline).
pub fn format_split(lines: &[SplitLine]) -> String {
    let mut s = String::new();
    for l in lines {
        s.push_str(&l.to_line());
        s.push('\n');
    }
    s
}
