//! One row of the paper's convergence figure: a training sample's input and, for each branch, its depth and
//! uncertainty at one step. Rows are assembled from the live view (the latest exchanged pair, the previews and
//! thumbnails sent with metrics), so they cost no extra traffic. An exchange carries no input picture: a row of
//! an exchange's step takes the thumbnail of the nearest step a branch sent one with its metrics.

use super::images::{self, Picture};
use crate::state::live::{LiveView, Thumbnail};
use mdd_api::prediction::CheckedPrediction;
use mdd_common::spec::Branch;
use serde::Serialize;

/// The five pictures of a row, in display order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ImageKind {
    Input,
    SupDepth,
    SupSigma,
    UnsupDepth,
    UnsupSigma,
}

impl ImageKind {
    pub const ALL: [ImageKind; 5] = [
        ImageKind::Input,
        ImageKind::SupDepth,
        ImageKind::SupSigma,
        ImageKind::UnsupDepth,
        ImageKind::UnsupSigma,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            ImageKind::Input => "input",
            ImageKind::SupDepth => "sup_depth",
            ImageKind::SupSigma => "sup_sigma",
            ImageKind::UnsupDepth => "unsup_depth",
            ImageKind::UnsupSigma => "unsup_sigma",
        }
    }

    pub fn parse(s: &str) -> Option<ImageKind> {
        ImageKind::ALL.into_iter().find(|k| k.as_str() == s)
    }

    /// Depth and uncertainty of a branch.
    fn of(branch: Branch) -> (ImageKind, ImageKind) {
        match branch {
            Branch::Sup => (ImageKind::SupDepth, ImageKind::SupSigma),
            Branch::Unsup => (ImageKind::UnsupDepth, ImageKind::UnsupSigma),
        }
    }
}

/// A rendered row.
#[derive(Clone, Debug)]
pub struct SampleRow {
    pub step: u64,
    pub generation: u64,
    pub sample_id: String,
    pub at_ms: i64,
    /// The pictures this row has (a single-branch job has no pictures of the other branch), in display order.
    pub images: Vec<(ImageKind, Picture)>,
    /// The step of the input picture: the row's own, or the nearest one with a thumbnail.
    pub input_step: Option<u64>,
}

impl SampleRow {
    pub fn image(&self, kind: ImageKind) -> Option<&Picture> {
        self.images.iter().find(|(k, _)| *k == kind).map(|(_, p)| p)
    }
}

/// What a row is made from: every branch's maps of one step and the input thumbnail of that step, or of the
/// nearest step when that step has none.
#[derive(Clone, Debug)]
pub struct RowSource {
    pub step: u64,
    pub thumbnail: Option<Thumbnail>,
    pub maps: Vec<(Branch, CheckedPrediction)>,
}

/// The thumbnail of `step`, else the one of the nearest step (the earlier on a tie).
fn nearest_thumbnail(thumbnails: &[Thumbnail], step: u64) -> Option<Thumbnail> {
    thumbnails
        .iter()
        .min_by_key(|t| (t.step.abs_diff(step), t.step))
        .cloned()
}

/// The newest step at which the live view holds maps of every branch in `branches`: from the latest
/// exchanged pair when it is of that step, otherwise from the previews sent with metrics.
pub fn assemble(live: &LiveView, job_id: &str, branches: &[Branch]) -> Option<RowSource> {
    let pair = live.latest_pair(job_id);
    let previews: Vec<(Branch, CheckedPrediction)> = branches
        .iter()
        .filter_map(|b| live.preview(job_id, *b).map(|p| (*b, p.maps)))
        .collect();
    let thumbnails: Vec<_> = branches
        .iter()
        .filter_map(|b| live.thumbnail(job_id, *b))
        .collect();
    let mut steps: Vec<u64> = previews.iter().map(|(_, m)| m.step()).collect();
    steps.extend(pair.as_ref().map(|p| p.step));
    steps.sort_unstable();
    steps.dedup();
    for step in steps.into_iter().rev() {
        let maps: Option<Vec<(Branch, CheckedPrediction)>> = branches
            .iter()
            .map(|b| {
                let from_pair = pair.as_ref().filter(|p| p.step == step).map(|p| match b {
                    Branch::Sup => p.sup.clone(),
                    Branch::Unsup => p.unsup.clone(),
                });
                let from_preview = || {
                    previews
                        .iter()
                        .find(|(pb, m)| pb == b && m.step() == step)
                        .map(|(_, m)| m.clone())
                };
                from_pair.or_else(from_preview).map(|m| (*b, m))
            })
            .collect();
        if let Some(maps) = maps {
            let thumbnail = nearest_thumbnail(&thumbnails, step);
            return Some(RowSource {
                step,
                thumbnail,
                maps,
            });
        }
    }
    None
}

impl RowSource {
    /// Colour the maps and check the thumbnail. A thumbnail that does not decode leaves the row without its
    /// input picture (and is logged); maps were checked when they arrived.
    pub fn render(&self, generation: u64, at_ms: i64) -> Result<SampleRow, images::PictureError> {
        let mut images = Vec::with_capacity(5);
        let mut input_step = None;
        if let Some(t) = &self.thumbnail {
            match images::thumbnail(&t.png, t.step) {
                Ok(p) => {
                    images.push((ImageKind::Input, p));
                    input_step = Some(t.step);
                }
                Err(e) => tracing::warn!(step = t.step, "{e}"),
            }
        }
        for (branch, maps) in &self.maps {
            let (depth, sigma) = images::depth_and_sigma(maps)?;
            let (dk, sk) = ImageKind::of(*branch);
            images.push((dk, depth));
            images.push((sk, sigma));
        }
        images.sort_by_key(|(k, _)| ImageKind::ALL.iter().position(|a| a == k));
        let sample_id = self
            .maps
            .first()
            .and_then(|(_, m)| m.sample_ids().first().cloned())
            .unwrap_or_default();
        Ok(SampleRow {
            step: self.step,
            generation,
            sample_id,
            at_ms,
            images,
            input_step,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::state::live::{LatestPair, Preview, Thumbnail};
    use mdd_api::codec::encode_f16;
    use mdd_api::pb;

    fn maps(step: u64, batch: u32, depth: f32) -> CheckedPrediction {
        let n = batch as usize * 4 * 6;
        CheckedPrediction::check(pb::Prediction {
            step,
            sample_ids: (0..batch).map(|i| format!("s{i}")).collect(),
            batch,
            height: 4,
            width: 6,
            dtype: pb::Dtype::F16 as i32,
            depth: encode_f16(&vec![depth; n]),
            log_sigma: encode_f16(&vec![-1.0; n]),
            signal: Default::default(),
        })
        .unwrap()
    }

    fn thumb(step: u64) -> Thumbnail {
        let png = mdd_common::viz::encode_png(&image::RgbImage::new(3, 2)).unwrap();
        Thumbnail {
            step,
            png: png.into(),
            at_ms: 0,
        }
    }

    #[test]
    fn a_mutual_row_comes_from_the_exchanged_pair_with_the_thumbnail_of_its_step() {
        let live = LiveView::default();
        let both = [Branch::Sup, Branch::Unsup];
        assert!(assemble(&live, "j", &both).is_none());
        live.set_pair(
            "j",
            LatestPair {
                step: 5,
                generation: 1,
                sup: maps(5, 2, 3.0),
                unsup: maps(5, 2, 4.0),
                at_ms: 0,
            },
        );
        live.set_thumbnail("j", Branch::Sup, thumb(5));
        let src = assemble(&live, "j", &both).unwrap();
        assert_eq!(src.step, 5);
        assert!(src.thumbnail.is_some());
        let row = src.render(1, 42).unwrap();
        let kinds: Vec<ImageKind> = row.images.iter().map(|(k, _)| *k).collect();
        assert_eq!(kinds, ImageKind::ALL.to_vec());
        assert_eq!(row.image(ImageKind::Input).unwrap().width, 3);
        let d = row.image(ImageKind::UnsupDepth).unwrap();
        assert_eq!((d.width, d.height), (6, 4));
        assert_eq!(row.sample_id, "s0");
    }

    #[test]
    fn previews_fill_in_when_the_pair_is_of_another_step_and_steps_must_agree() {
        let live = LiveView::default();
        let both = [Branch::Sup, Branch::Unsup];
        live.set_pair(
            "j",
            LatestPair {
                step: 7,
                generation: 1,
                sup: maps(7, 2, 3.0),
                unsup: maps(7, 2, 4.0),
                at_ms: 0,
            },
        );
        let preview = |step| Preview {
            maps: maps(step, 1, 2.0),
            at_ms: 0,
        };
        live.set_preview("j", Branch::Sup, preview(8));
        live.set_preview("j", Branch::Unsup, preview(8));
        live.set_thumbnail("j", Branch::Unsup, thumb(8));
        // The previews' step 8 is newer than the pair's step 7.
        let src = assemble(&live, "j", &both).unwrap();
        assert_eq!((src.step, src.thumbnail.is_some()), (8, true));
        assert!(src
            .maps
            .iter()
            .all(|(_, m)| m.batch() == 1 && m.step() == 8));
        // Without previews the pair's step makes a row, without an input picture.
        let live2 = LiveView::default();
        live2.set_pair("j", live.latest_pair("j").unwrap());
        let src = assemble(&live2, "j", &both).unwrap();
        assert_eq!((src.step, src.thumbnail.is_some()), (7, false));
        // A single-branch job uses its preview alone.
        let src = assemble(&live, "k", &[Branch::Unsup]);
        assert!(src.is_none());
        live.set_preview("k", Branch::Unsup, preview(3));
        live.set_thumbnail("k", Branch::Unsup, thumb(3));
        let row = assemble(&live, "k", &[Branch::Unsup])
            .unwrap()
            .render(1, 0)
            .unwrap();
        let kinds: Vec<ImageKind> = row.images.iter().map(|(k, _)| *k).collect();
        assert_eq!(
            kinds,
            vec![
                ImageKind::Input,
                ImageKind::UnsupDepth,
                ImageKind::UnsupSigma
            ]
        );
        // Previews of different steps do not make a row.
        live.set_preview("m", Branch::Sup, preview(2));
        live.set_preview("m", Branch::Unsup, preview(3));
        assert!(assemble(&live, "m", &both).is_none());
    }

    #[test]
    fn a_row_of_an_exchange_step_takes_the_input_of_the_nearest_step() {
        // metrics_every = 4: thumbnails at step 8 (sup) and 4 (unsup); the last exchange is of step 9, whose
        // reports carried no thumbnail.
        let live = LiveView::default();
        let both = [Branch::Sup, Branch::Unsup];
        live.set_pair(
            "j",
            LatestPair {
                step: 9,
                generation: 1,
                sup: maps(9, 2, 3.0),
                unsup: maps(9, 2, 4.0),
                at_ms: 0,
            },
        );
        live.set_thumbnail("j", Branch::Sup, thumb(8));
        live.set_thumbnail("j", Branch::Unsup, thumb(4));
        let src = assemble(&live, "j", &both).unwrap();
        assert_eq!(src.step, 9);
        assert_eq!(src.thumbnail.as_ref().map(|t| t.step), Some(8));
        let row = src.render(1, 0).unwrap();
        let kinds: Vec<ImageKind> = row.images.iter().map(|(k, _)| *k).collect();
        assert_eq!(kinds, ImageKind::ALL.to_vec(), "the input tile is filled");
        assert_eq!((row.step, row.input_step), (9, Some(8)));
        // The row's own step wins, and of two equally near steps the earlier.
        let own = [thumb(4), thumb(9), thumb(10)];
        assert_eq!(nearest_thumbnail(&own, 9).map(|t| t.step), Some(9));
        assert_eq!(
            nearest_thumbnail(&[thumb(10), thumb(8)], 9).map(|t| t.step),
            Some(8)
        );
        assert!(nearest_thumbnail(&[], 9).is_none());
    }

    #[test]
    fn image_names_round_trip() {
        for k in ImageKind::ALL {
            assert_eq!(ImageKind::parse(k.as_str()), Some(k));
        }
        assert_eq!(ImageKind::parse("depth"), None);
    }
}
