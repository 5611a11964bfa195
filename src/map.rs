//! A dense row-major 2-D float map: network outputs after leaving the tensor
//! world, depth images, filtered quality maps. Kept deliberately simple so the
//! pure post-processing and geometry code does not depend on candle.

#[derive(Clone, Debug, PartialEq)]
pub struct Map2 {
    pub height: usize,
    pub width: usize,
    /// Row-major, `data[row * width + col]`.
    pub data: Vec<f32>,
}

impl Map2 {
    pub fn new(height: usize, width: usize, data: Vec<f32>) -> Self {
        assert_eq!(
            data.len(),
            height * width,
            "Map2 data length != height * width"
        );
        Map2 {
            height,
            width,
            data,
        }
    }

    pub fn filled(height: usize, width: usize, value: f32) -> Self {
        Map2 {
            height,
            width,
            data: vec![value; height * width],
        }
    }

    #[inline]
    pub fn get(&self, row: usize, col: usize) -> f32 {
        self.data[row * self.width + col]
    }

    #[inline]
    pub fn set(&mut self, row: usize, col: usize, value: f32) {
        self.data[row * self.width + col] = value;
    }

    pub fn map(&self, f: impl Fn(f32) -> f32) -> Map2 {
        Map2 {
            height: self.height,
            width: self.width,
            data: self.data.iter().map(|&v| f(v)).collect(),
        }
    }

    /// The top-left `height` x `width` part (the frame inside a padded
    /// full-frame output); the map itself when it already has that size.
    pub fn top_left(self, height: usize, width: usize) -> Map2 {
        assert!(
            height <= self.height && width <= self.width,
            "top_left outside the map"
        );
        if (height, width) == (self.height, self.width) {
            return self;
        }
        let data = self
            .data
            .chunks_exact(self.width)
            .take(height)
            .flat_map(|row| &row[..width])
            .copied()
            .collect();
        Map2::new(height, width, data)
    }

    /// Largest absolute element-wise difference; panics on shape mismatch.
    pub fn max_abs_diff(&self, other: &Map2) -> f32 {
        assert_eq!((self.height, self.width), (other.height, other.width));
        self.data
            .iter()
            .zip(&other.data)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max)
    }
}

impl Map2 {
    /// From a tensor whose non-unit dims are `[H, W]` (e.g. `[1,1,H,W]`), as f32.
    pub fn from_tensor(t: &candle_core::Tensor) -> candle_core::Result<Map2> {
        let dims: Vec<usize> = t.dims().iter().copied().filter(|&d| d != 1).collect();
        let (h, w) = match dims.as_slice() {
            [h, w] => (*h, *w),
            [w] => (1, *w),
            [] => (1, 1),
            _ => candle_core::bail!("Map2::from_tensor: expected a 2-D map, got {:?}", t.dims()),
        };
        let data = t
            .to_dtype(candle_core::DType::F32)?
            .flatten_all()?
            .to_vec1::<f32>()?;
        Ok(Map2::new(h, w, data))
    }
}
