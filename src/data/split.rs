//! Train / validation splits: image-wise (shuffled with a seed) and object-wise
//! (contiguous, as the reference's `ds_shuffle=False` split over the sorted list).
//!
//! Object-wise units: Jacquard samples of one object folder stay together; Cornell
//! has no object labels in its files (a folder holds many objects), so its units are
//! the samples in sorted order, where consecutive numbers are views of one object.
//! The shuffle is our own (splitmix64 + Fisher-Yates), not numpy's: the same seed
//! gives the same split on every platform, but not the reference's random split.

use std::fmt;
use std::str::FromStr;

use super::{Dataset, DatasetFormat};
use crate::error::{Error, Result};

/// The reference training scripts' seed.
pub const DEFAULT_SEED: u64 = 42;

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SplitKind {
    /// Every sample in both parts (evaluate on everything).
    All,
    /// Shuffle, then the first `train_fraction` for training, the rest for validation.
    ImageFraction { train_fraction: f64, seed: u64 },
    /// Shuffle, cut into `folds` near-equal folds; fold `fold` (0-based) validates.
    ImageFold {
        fold: usize,
        folds: usize,
        seed: u64,
    },
    /// Contiguous: the first `train_fraction` of the units train.
    ObjectFraction { train_fraction: f64 },
    /// Contiguous folds over the units; fold `fold` (0-based) validates.
    ObjectFold { fold: usize, folds: usize },
}

impl FromStr for SplitKind {
    type Err = Error;

    /// `all`, `image:K/F`, `image:FRAC`, `object:K/F`, `object:FRAC`; image splits
    /// take an optional `@SEED` (default 42), e.g. `image:0.9@7`.
    fn from_str(s: &str) -> Result<SplitKind> {
        let bad = |why: &str| {
            Error::invalid(format!(
                "split '{s}': {why} (all, image:K/F, image:FRAC[@SEED], object:K/F, object:FRAC)"
            ))
        };
        if s == "all" {
            return Ok(SplitKind::All);
        }
        let (kind, rest) = s.split_once(':').ok_or_else(|| bad("missing ':'"))?;
        let (body, seed) = match rest.split_once('@') {
            Some((b, seed)) if kind == "image" => (
                b,
                seed.parse::<u64>()
                    .map_err(|_| bad("seed is not an integer"))?,
            ),
            Some(_) => return Err(bad("only image splits take a seed")),
            None => (rest, DEFAULT_SEED),
        };
        let image = match kind {
            "image" => true,
            "object" => false,
            _ => return Err(bad("unknown kind")),
        };
        if let Some((k, f)) = body.split_once('/') {
            let (fold, folds) = match (k.parse::<usize>(), f.parse::<usize>()) {
                (Ok(k), Ok(f)) => (k, f),
                _ => return Err(bad("K/F must be integers")),
            };
            if folds < 2 || fold >= folds {
                return Err(bad("need F >= 2 and 0 <= K < F"));
            }
            return Ok(if image {
                SplitKind::ImageFold { fold, folds, seed }
            } else {
                SplitKind::ObjectFold { fold, folds }
            });
        }
        let train_fraction: f64 = body.parse().map_err(|_| bad("bad fraction"))?;
        if !(train_fraction > 0.0 && train_fraction < 1.0) {
            return Err(bad("the fraction must be in (0, 1)"));
        }
        Ok(if image {
            SplitKind::ImageFraction {
                train_fraction,
                seed,
            }
        } else {
            SplitKind::ObjectFraction { train_fraction }
        })
    }
}

impl fmt::Display for SplitKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            SplitKind::All => write!(f, "all"),
            SplitKind::ImageFraction {
                train_fraction,
                seed,
            } => write!(f, "image:{train_fraction}@{seed}"),
            SplitKind::ImageFold { fold, folds, seed } => write!(f, "image:{fold}/{folds}@{seed}"),
            SplitKind::ObjectFraction { train_fraction } => write!(f, "object:{train_fraction}"),
            SplitKind::ObjectFold { fold, folds } => write!(f, "object:{fold}/{folds}"),
        }
    }
}

fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// `0..n` shuffled deterministically by `seed`.
pub fn shuffled(n: usize, seed: u64) -> Vec<usize> {
    let mut v: Vec<usize> = (0..n).collect();
    let mut state = seed;
    for i in (1..n).rev() {
        let j = ((splitmix64(&mut state) as u128 * (i as u128 + 1)) >> 64) as usize;
        v.swap(i, j);
    }
    v
}

/// Consecutive samples of one object (Jacquard) or single samples (Cornell).
fn units(ds: &Dataset) -> Vec<Vec<usize>> {
    let mut out: Vec<Vec<usize>> = Vec::new();
    for (i, s) in ds.samples.iter().enumerate() {
        let same =
            ds.format == DatasetFormat::Jacquard && i > 0 && ds.samples[i - 1].object == s.object;
        match out.last_mut() {
            Some(u) if same => u.push(i),
            _ => out.push(vec![i]),
        }
    }
    out
}

/// `floor(k * n / folds)`: fold boundaries, every fold non-empty when n >= folds.
fn bound(k: usize, n: usize, folds: usize) -> usize {
    k * n / folds
}

/// Splits `order` (units of sample indices) into (train, val) by unit positions `lo..hi`.
fn take(order: &[Vec<usize>], lo: usize, hi: usize) -> (Vec<usize>, Vec<usize>) {
    let (mut train, mut val) = (Vec::new(), Vec::new());
    for (pos, u) in order.iter().enumerate() {
        if (lo..hi).contains(&pos) {
            val.extend(u);
        } else {
            train.extend(u);
        }
    }
    (train, val)
}

/// (train indices, validation indices) into `ds.samples`. Image-wise parts keep the
/// shuffled order; object-wise parts are in dataset order.
pub fn split(ds: &Dataset, kind: &SplitKind) -> Result<(Vec<usize>, Vec<usize>)> {
    let n = ds.samples.len();
    let (order, what): (Vec<Vec<usize>>, &str) = match kind {
        SplitKind::All => return Ok(((0..n).collect(), (0..n).collect())),
        SplitKind::ImageFraction { seed, .. } | SplitKind::ImageFold { seed, .. } => (
            shuffled(n, *seed).into_iter().map(|i| vec![i]).collect(),
            "images",
        ),
        SplitKind::ObjectFraction { .. } | SplitKind::ObjectFold { .. } => (
            units(ds),
            match ds.format {
                DatasetFormat::Jacquard => "objects",
                DatasetFormat::Cornell => "images",
            },
        ),
    };
    let u = order.len();
    let (lo, hi) = match *kind {
        SplitKind::ImageFraction { train_fraction, .. }
        | SplitKind::ObjectFraction { train_fraction } => {
            ((train_fraction * u as f64).floor() as usize, u)
        }
        SplitKind::ImageFold { fold, folds, .. } | SplitKind::ObjectFold { fold, folds } => {
            if u < folds {
                return Err(Error::invalid(format!(
                    "split {kind}: {u} {what} cannot make {folds} folds"
                )));
            }
            (bound(fold, u, folds), bound(fold + 1, u, folds))
        }
        SplitKind::All => unreachable!("returned above"),
    };
    let (train, val) = take(&order, lo, hi);
    if train.is_empty() || val.is_empty() {
        return Err(Error::invalid(format!(
            "split {kind} of {u} {what} leaves an empty part"
        )));
    }
    Ok((train, val))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::SampleRef;
    use std::path::PathBuf;

    fn ds(format: DatasetFormat, objects: &[&str]) -> Dataset {
        let samples = objects
            .iter()
            .enumerate()
            .map(|(i, o)| SampleRef {
                id: format!("{i}"),
                object: o.to_string(),
                rgb: PathBuf::new(),
                depth: PathBuf::new(),
                grasps: PathBuf::new(),
                neg_grasps: None,
                mask: None,
            })
            .collect();
        Dataset { format, samples }
    }

    #[test]
    fn parses_and_prints() {
        for s in [
            "all",
            "image:1/5@42",
            "image:0.9@7",
            "object:0/4",
            "object:0.9",
        ] {
            assert_eq!(s.parse::<SplitKind>().unwrap().to_string(), s);
        }
        assert_eq!(
            "image:2/5".parse::<SplitKind>().unwrap(),
            SplitKind::ImageFold {
                fold: 2,
                folds: 5,
                seed: 42
            }
        );
        for bad in [
            "image:5/5",
            "image:1/1",
            "object:0.9@3",
            "image:1.5",
            "x:1/2",
            "image",
        ] {
            assert!(bad.parse::<SplitKind>().is_err(), "{bad}");
        }
    }

    #[test]
    fn image_folds_partition_the_samples() {
        let d = ds(DatasetFormat::Cornell, &["01"; 23]);
        let mut seen = [0; 23];
        for k in 0..5 {
            let kind = SplitKind::ImageFold {
                fold: k,
                folds: 5,
                seed: 1,
            };
            let (train, val) = split(&d, &kind).unwrap();
            assert_eq!(train.len() + val.len(), 23);
            assert!((4..=5).contains(&val.len()));
            val.iter().for_each(|&i| seen[i] += 1);
            assert_eq!(split(&d, &kind).unwrap().1, val, "deterministic");
        }
        assert!(seen.iter().all(|&c| c == 1));
        let (a, _) = split(&d, &"image:0.9@1".parse().unwrap()).unwrap();
        let (b, _) = split(&d, &"image:0.9@2".parse().unwrap()).unwrap();
        assert_eq!(a.len(), 20);
        assert_ne!(a, b, "the seed matters");
    }

    #[test]
    fn object_folds_keep_objects_together() {
        let d = ds(
            DatasetFormat::Jacquard,
            &["a", "a", "a", "b", "b", "c", "d", "d", "e", "e"],
        );
        let (train, val) = split(&d, &SplitKind::ObjectFold { fold: 1, folds: 5 }).unwrap();
        assert_eq!(val, vec![3, 4]);
        assert_eq!(train, vec![0, 1, 2, 5, 6, 7, 8, 9]);
        let (train, val) = split(
            &d,
            &SplitKind::ObjectFraction {
                train_fraction: 0.8,
            },
        )
        .unwrap();
        assert_eq!((train.len(), val), (8, vec![8, 9]));
        assert!(split(&d, &SplitKind::ObjectFold { fold: 0, folds: 6 }).is_err());
        // Cornell: contiguous over samples, as the reference's unshuffled split.
        let c = ds(DatasetFormat::Cornell, &["01"; 10]);
        let (train, val) = split(&c, &"object:0.9".parse().unwrap()).unwrap();
        assert_eq!((train, val), ((0..9).collect(), vec![9]));
        let (_, val) = split(&c, &SplitKind::All).unwrap();
        assert_eq!(val.len(), 10);
    }
}
