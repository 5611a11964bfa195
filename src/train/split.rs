//! Train / validation splits: `image:K/F` (samples shuffled with the seed, fold
//! F of K held out), `object:K/F` (contiguous folds of the dataset order, which
//! groups the views of one object), `all` (train on everything, no validation).

use std::fmt;
use std::str::FromStr;

use super::rng::Rng;
use crate::error::Error;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Split {
    Image { folds: usize, fold: usize },
    Object { folds: usize, fold: usize },
    All,
}

impl Split {
    /// (train indices, validation indices) of `0..n`. The validation fold is
    /// `[fold * n / folds, (fold + 1) * n / folds)` of the (shuffled) order.
    pub fn partition(&self, n: usize, seed: u64) -> (Vec<usize>, Vec<usize>) {
        let mut order: Vec<usize> = (0..n).collect();
        let (folds, fold) = match *self {
            Split::All => return (order, Vec::new()),
            Split::Image { folds, fold } => {
                // Its own stream: the split must not depend on anything else drawn.
                Rng::new(seed ^ 0x5EED_5B17).shuffle(&mut order);
                (folds, fold)
            }
            Split::Object { folds, fold } => (folds, fold),
        };
        let (lo, hi) = (fold * n / folds, (fold + 1) * n / folds);
        let val = order[lo..hi].to_vec();
        let mut train: Vec<usize> = order[..lo].to_vec();
        train.extend_from_slice(&order[hi..]);
        (train, val)
    }
}

impl FromStr for Split {
    type Err = Error;
    fn from_str(s: &str) -> Result<Split, Error> {
        let bad = || {
            Error::invalid(format!(
                "split '{s}': expected image:K/F, object:K/F (fold F of K held out, 0 <= F < K) or all"
            ))
        };
        if s == "all" {
            return Ok(Split::All);
        }
        let (kind, rest) = s.split_once(':').ok_or_else(bad)?;
        let (k, f) = rest.split_once('/').ok_or_else(bad)?;
        let folds: usize = k.trim().parse().map_err(|_| bad())?;
        let fold: usize = f.trim().parse().map_err(|_| bad())?;
        if folds < 2 || fold >= folds {
            return Err(bad());
        }
        match kind {
            "image" => Ok(Split::Image { folds, fold }),
            "object" => Ok(Split::Object { folds, fold }),
            _ => Err(bad()),
        }
    }
}

impl fmt::Display for Split {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Split::Image { folds, fold } => write!(f, "image:{folds}/{fold}"),
            Split::Object { folds, fold } => write!(f, "object:{folds}/{fold}"),
            Split::All => f.write_str("all"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_partitions() {
        assert_eq!("all".parse::<Split>().unwrap(), Split::All);
        let s: Split = "object:5/1".parse().unwrap();
        assert_eq!(s.to_string(), "object:5/1");
        let (train, val) = s.partition(10, 0);
        assert_eq!(val, vec![2, 3]);
        assert_eq!(train.len(), 8);
        for bad in [
            "image:1/0",
            "image:5/5",
            "object:5",
            "fold:5/1",
            "image:x/1",
        ] {
            assert!(bad.parse::<Split>().is_err(), "{bad}");
        }
        let s: Split = "image:5/0".parse().unwrap();
        let (t1, v1) = s.partition(20, 3);
        assert_eq!(s.partition(20, 3), (t1.clone(), v1.clone()));
        assert_eq!(v1.len(), 4);
        let mut all: Vec<usize> = t1.iter().chain(&v1).copied().collect();
        all.sort();
        assert_eq!(all, (0..20).collect::<Vec<_>>());
        assert_ne!(v1, vec![0, 1, 2, 3]);
    }
}
