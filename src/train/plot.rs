//! Training curves as SVG line plots, drawn by `plotters`: axes with labelled
//! ticks, a title, axis names and a legend with each series' name.
//!
//! SVG, not PNG: plotters' bitmap backend needs a font rasteriser (system
//! fontconfig or a bundled font file) to draw any text, while SVG text is laid
//! out by whatever shows the file (a browser, an image viewer, the GitHub
//! page), so the crate needs no font at all here.

use std::path::Path;

use plotters::prelude::*;

use crate::error::{Error, Result};

pub struct Series {
    pub name: String,
    pub colour: [u8; 3],
    pub points: Vec<(f64, f64)>,
}

impl Series {
    pub fn new(name: &str, colour: [u8; 3], points: Vec<(f64, f64)>) -> Series {
        Series {
            name: name.to_string(),
            colour,
            points,
        }
    }
}

const SIZE: (u32, u32) = (720, 420);

/// The points of a series that can be drawn (finite; positive on a log axis).
fn drawable(s: &Series, log_y: bool) -> Vec<(f64, f64)> {
    s.points
        .iter()
        .copied()
        .filter(|&(x, y)| x.is_finite() && y.is_finite() && (!log_y || y > 0.0))
        .collect()
}

/// The plotted ranges: every drawable point, 5 % headroom on y, never empty.
fn ranges(series: &[Series], log_y: bool) -> ((f64, f64), (f64, f64)) {
    let all: Vec<(f64, f64)> = series.iter().flat_map(|s| drawable(s, log_y)).collect();
    if all.is_empty() {
        return ((0.0, 1.0), if log_y { (0.1, 1.0) } else { (0.0, 1.0) });
    }
    let fold = |f: fn(&(f64, f64)) -> f64, pick: fn(f64, f64) -> f64, init: f64| {
        all.iter().map(f).fold(init, pick)
    };
    let (x0, mut x1) = (
        fold(|p| p.0, f64::min, f64::INFINITY),
        fold(|p| p.0, f64::max, f64::NEG_INFINITY),
    );
    let (mut y0, mut y1) = (
        fold(|p| p.1, f64::min, f64::INFINITY),
        fold(|p| p.1, f64::max, f64::NEG_INFINITY),
    );
    if x1 - x0 < 1e-12 {
        x1 = x0 + 1.0;
    }
    if log_y {
        // Headroom by a factor, which is what 5 % is on a log axis.
        let f = if y1 / y0 < 1.0 + 1e-9 {
            2.0
        } else {
            (y1 / y0).powf(0.05)
        };
        (y0, y1) = (y0 / f, y1 * f);
    } else {
        if y1 - y0 < 1e-12 {
            (y0, y1) = (y0 - 0.5, y1 + 0.5);
        }
        let pad = 0.05 * (y1 - y0);
        (y0, y1) = (y0 - pad, y1 + pad);
    }
    ((x0, x1), (y0, y1))
}

fn drawing<E: std::fmt::Debug>(path: &Path) -> impl Fn(E) -> Error + '_ {
    move |e| Error::io(path, std::io::Error::other(format!("plot: {e:?}")))
}

/// Plot `series` (x, y) to `path` as SVG, y on a log axis when `log_y`
/// (non-positive y dropped), each series in its colour and named in the legend.
pub fn line_plot(path: &Path, series: &[Series], title: &str, log_y: bool) -> Result<()> {
    let root = SVGBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE).map_err(drawing(path))?;
    let ((x0, x1), (y0, y1)) = ranges(series, log_y);
    let mut builder = ChartBuilder::on(&root);
    builder
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70);
    // The two axis kinds are different types, hence one drawing per kind.
    macro_rules! draw_on {
        ($chart:expr) => {{
            let mut chart = $chart;
            chart
                .configure_mesh()
                .x_desc("epoch")
                .light_line_style(RGBColor(235, 235, 235))
                .draw()
                .map_err(drawing(path))?;
            for s in series {
                let colour = RGBColor(s.colour[0], s.colour[1], s.colour[2]);
                let pts = drawable(s, log_y);
                chart
                    .draw_series(LineSeries::new(pts.iter().copied(), colour.stroke_width(2)))
                    .map_err(drawing(path))?
                    .label(s.name.as_str())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
                    });
                chart
                    .draw_series(pts.iter().map(|&p| Circle::new(p, 3, colour.filled())))
                    .map_err(drawing(path))?;
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(drawing(path))?;
        }};
    }
    if log_y {
        draw_on!(builder
            .build_cartesian_2d(x0..x1, (y0..y1).log_scale())
            .map_err(drawing(path))?);
    } else {
        draw_on!(builder
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(drawing(path))?);
    }
    root.present().map_err(drawing(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_cover_the_points_with_headroom() {
        let s = Series::new(
            "a",
            [0, 0, 0],
            vec![(1.0, 0.5), (3.0, 0.1), (2.0, f64::NAN)],
        );
        let ((x0, x1), (y0, y1)) = ranges(std::slice::from_ref(&s), false);
        assert_eq!((x0, x1), (1.0, 3.0));
        assert!((y0 - 0.08).abs() < 1e-12 && (y1 - 0.52).abs() < 1e-12);
        // Log axis: a factor of 5^0.05 either side; non-positive y dropped.
        let s = Series::new("a", [0, 0, 0], vec![(1.0, 0.5), (2.0, 0.1), (3.0, 0.0)]);
        let ((_, x1), (y0, y1)) = ranges(&[s], true);
        let f = 5f64.powf(0.05);
        assert_eq!(x1, 2.0);
        assert!((y0 - 0.1 / f).abs() < 1e-12 && (y1 - 0.5 * f).abs() < 1e-12);
        // Nothing to draw, or one point: still a valid range.
        assert_eq!(ranges(&[], false), ((0.0, 1.0), (0.0, 1.0)));
        let one = Series::new("a", [0, 0, 0], vec![(4.0, 2.0)]);
        assert_eq!(ranges(&[one], true), ((4.0, 5.0), (1.0, 4.0)));
    }

    #[test]
    fn plot_draws_each_series_in_its_colour_with_its_name() {
        let dir = std::env::temp_dir().join(format!("graspd-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("p.svg");
        let a = Series::new(
            "total",
            [255, 0, 0],
            vec![(1.0, 0.5), (2.0, 0.25), (3.0, 0.1)],
        );
        let b = Series::new("width", [0, 0, 255], vec![(1.0, 0.05), (2.0, 0.02)]);
        line_plot(&p, &[a, b], "train loss", true).unwrap();
        let svg = std::fs::read_to_string(&p).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("width=\"720\""));
        for text in ["train loss", "total", "width", "epoch"] {
            assert!(
                svg.contains(&format!(">{text}<")) || svg.contains(&format!(">\n{text}\n<")),
                "{text}: {svg}"
            );
        }
        assert!(svg.contains("#FF0000") && svg.contains("#0000FF"), "{svg}");
        // An empty history (no validation) still writes a valid plot.
        line_plot(&p, &[Series::new("val", [0, 0, 0], vec![])], "v", false).unwrap();
        assert!(std::fs::read_to_string(&p).unwrap().contains("</svg>"));
        std::fs::remove_dir_all(&dir).ok();
    }
}
