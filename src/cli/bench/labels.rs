//! Labels of the cross-source benchmark's takes: where a take comes from, the Bandai Namco
//! label files and names, and the frame rates a run may use.

use anyhow::Result;
use mocapdb::take::Take;
use serde::Serialize;

/// Where a take of the cross-source benchmark comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Source {
    Cmu,
    Bandai,
    Other,
}

/// A take with what the cross-source benchmark knows of it.
#[derive(Debug, Clone)]
pub struct LabelledTake {
    pub take: Take,
    pub source: Source,
    /// The class a hit must share to be relevant: a Bandai take's content label (`walk`,
    /// `walk-turn-left`...), a CMU trial's class from the manifest (`walk`, `run`, `other`).
    /// `None`: never relevant (still in the database, as a distractor).
    pub label: Option<String>,
    /// A Bandai take's style label (`normal`, `angry`...).
    pub style: Option<String>,
}

/// A Bandai take's labels.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BandaiLabel {
    pub content: String,
    pub style: String,
}

/// The lines of a Bandai `content_label.txt` or `style_label.txt`, in order, without the
/// `dataset-N_` prefix (`dataset-1_walk` is `walk`).
pub fn bandai_label_names(text: &str) -> Vec<String> {
    text.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .map(|l| strip_dataset_prefix(l).to_string())
        .collect()
}

pub(super) fn strip_dataset_prefix(s: &str) -> &str {
    if let Some(rest) = s.strip_prefix("dataset-") {
        if let Some((n, tail)) = rest.split_once('_') {
            if !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()) {
                return tail;
            }
        }
    }
    s
}

/// A Bandai take's labels from its JSON (`{"content": i, "style": j}`, 0-based indices into the
/// label files' lines, as [`bandai_label_names`] reads them).
pub fn bandai_label(json: &str, contents: &[String], styles: &[String]) -> Result<BandaiLabel> {
    #[derive(serde::Deserialize)]
    struct Raw {
        content: usize,
        style: usize,
    }
    let raw: Raw = serde_json::from_str(json)
        .map_err(|e| anyhow::anyhow!("expected {{\"content\": i, \"style\": j}}: {e}"))?;
    let pick = |list: &[String], i: usize, what: &str| {
        list.get(i).cloned().ok_or_else(|| {
            anyhow::anyhow!(
                "{what} {i} is not in the label file ({} labels)",
                list.len()
            )
        })
    };
    Ok(BandaiLabel {
        content: pick(contents, raw.content, "content")?,
        style: pick(styles, raw.style, "style")?,
    })
}

/// The labels a Bandai file name says: `dataset-N_<content>_<style>_<id>` (contents and styles
/// hold `-`, never `_`).
pub fn bandai_name_label(stem: &str) -> Option<BandaiLabel> {
    let rest = strip_dataset_prefix(stem);
    if rest.len() == stem.len() {
        return None;
    }
    let mut parts = rest.rsplitn(3, '_');
    let id = parts.next()?;
    let style = parts.next()?;
    let content = parts.next()?;
    if id.is_empty() || !id.bytes().all(|b| b.is_ascii_digit()) || style.is_empty() {
        return None;
    }
    if content.is_empty() {
        return None;
    }
    Some(BandaiLabel {
        content: content.to_string(),
        style: style.to_string(),
    })
}

/// The frame rate takes are compared at.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum Rate {
    /// Every take at its own rate.
    Native,
    /// Every take resampled to the lowest rate among the database and query takes.
    Lowest,
    /// Every take resampled to this rate (fps).
    Fps(f64),
}

impl Rate {
    /// `native`, `lowest` or a number of frames per second.
    pub fn parse(s: &str) -> Option<Rate> {
        match s.trim() {
            "native" => Some(Rate::Native),
            "lowest" | "common" => Some(Rate::Lowest),
            v => v
                .parse::<f64>()
                .ok()
                .filter(|f| f.is_finite() && *f > 0.0)
                .map(Rate::Fps),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bandai_label_files_lose_their_dataset_prefix() {
        let names = bandai_label_names("dataset-1_walk\ndataset-1_walk-back\r\n\ndataset-2_run");
        assert_eq!(names, ["walk", "walk-back", "run"]);
        // Lines without the prefix are kept as they are.
        assert_eq!(
            bandai_label_names("walk\ndataset-x_run"),
            ["walk", "dataset-x_run"]
        );
    }

    #[test]
    fn bandai_json_indexes_the_label_files() {
        let contents = bandai_label_names("dataset-1_walk\ndataset-1_run\ndataset-1_bow");
        let styles = bandai_label_names("dataset-1_normal\ndataset-1_happy\ndataset-1_angry");
        let l = bandai_label(r#"{"content": 1, "style": 2}"#, &contents, &styles).unwrap();
        assert_eq!(
            l,
            BandaiLabel {
                content: "run".into(),
                style: "angry".into()
            }
        );
        assert!(bandai_label(r#"{"content": 3, "style": 0}"#, &contents, &styles).is_err());
        assert!(bandai_label(r#"{"content": 0}"#, &contents, &styles).is_err());
        assert!(bandai_label("not json", &contents, &styles).is_err());
    }

    #[test]
    fn bandai_file_names_say_content_and_style() {
        let l = bandai_name_label("dataset-2_walk-turn-left_normal_012").unwrap();
        assert_eq!(
            (l.content.as_str(), l.style.as_str()),
            ("walk-turn-left", "normal")
        );
        let l = bandai_name_label("dataset-1_walk_not-confident_001").unwrap();
        assert_eq!(
            (l.content.as_str(), l.style.as_str()),
            ("walk", "not-confident")
        );
        assert_eq!(bandai_name_label("02_01"), None);
        assert_eq!(bandai_name_label("dataset-1_walk_001"), None);
        assert_eq!(bandai_name_label("dataset-1_walk_angry_x1"), None);
    }

    #[test]
    fn rates_parse() {
        assert_eq!(Rate::parse("native"), Some(Rate::Native));
        assert_eq!(Rate::parse("lowest"), Some(Rate::Lowest));
        assert_eq!(Rate::parse("30"), Some(Rate::Fps(30.0)));
        assert_eq!(Rate::parse("0"), None);
        assert_eq!(Rate::parse("fast"), None);
    }
}
