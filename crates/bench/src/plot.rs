//! PNG figures for the experiments (plotters, bitmap backend): heat maps over a 2-D grid with
//! a colour bar and an optional zero contour, and histograms.
//!
//! Text needs a font: the first TrueType font found among [`FONT_CANDIDATES`] is registered
//! as `sans-serif`. Without one, the figures are drawn without any text (no title, axis labels
//! or tick numbers) rather than failing.

use super::BenchError;
use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

/// Fonts tried in order.
pub const FONT_CANDIDATES: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
];

/// Whether a font was found and registered (done once).
pub fn has_font() -> bool {
    static FONT: OnceLock<bool> = OnceLock::new();
    *FONT.get_or_init(|| {
        for path in FONT_CANDIDATES {
            if let Ok(bytes) = std::fs::read(path) {
                // the registry needs 'static bytes: one font, leaked once per process
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        false
    })
}

/// A colour scale: linear interpolation between evenly spaced stops.
#[derive(Debug, Clone, Copy)]
pub struct ColorScale(pub &'static [(u8, u8, u8)]);

/// Viridis (dark blue to yellow), for probabilities.
pub const VIRIDIS: ColorScale = ColorScale(&[
    (68, 1, 84),
    (70, 50, 127),
    (54, 92, 141),
    (39, 127, 143),
    (31, 162, 136),
    (74, 194, 110),
    (160, 219, 57),
    (254, 232, 37),
]);

/// Red (in collision) through white to blue (free), for signed distances centred on zero.
pub const DIVERGING: ColorScale = ColorScale(&[
    (103, 0, 31),
    (214, 96, 77),
    (253, 219, 199),
    (247, 247, 247),
    (209, 229, 240),
    (67, 147, 195),
    (5, 48, 97),
]);

impl ColorScale {
    /// The colour at `t` in `[0, 1]` (clamped).
    pub fn at(&self, t: f64) -> RGBColor {
        let stops = self.0;
        let t = if t.is_finite() {
            t.clamp(0.0, 1.0)
        } else {
            0.0
        };
        let x = t * (stops.len() - 1) as f64;
        let i = (x.floor() as usize).min(stops.len() - 2);
        let w = x - i as f64;
        let mix = |a: u8, b: u8| (a as f64 + w * (b as f64 - a as f64)).round() as u8;
        let (a, b) = (stops[i], stops[i + 1]);
        RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
    }
}

/// A scalar field on a regular grid over `[x0, x1] x [y0, y1]`.
#[derive(Debug, Clone)]
pub struct Grid {
    /// Horizontal range.
    pub x: (f64, f64),
    /// Vertical range.
    pub y: (f64, f64),
    /// Cells along x.
    pub nx: usize,
    /// Cells along y.
    pub ny: usize,
    /// `values[iy * nx + ix]`, the value at the centre of cell `(ix, iy)`.
    pub values: Vec<f64>,
}

impl Grid {
    /// Evaluates `f(x, y)` at every cell centre.
    pub fn centres(x: (f64, f64), y: (f64, f64), nx: usize, ny: usize) -> Vec<(f64, f64)> {
        let (dx, dy) = ((x.1 - x.0) / nx as f64, (y.1 - y.0) / ny as f64);
        (0..ny)
            .flat_map(|iy| {
                (0..nx).map(move |ix| (x.0 + (ix as f64 + 0.5) * dx, y.0 + (iy as f64 + 0.5) * dy))
            })
            .collect()
    }
}

/// What a heat map shows.
#[derive(Debug, Clone)]
pub struct Heatmap<'a> {
    /// Title above the chart.
    pub title: &'a str,
    /// Axis names.
    pub axes: (&'a str, &'a str),
    /// The field.
    pub grid: &'a Grid,
    /// Value range mapped onto the colour scale.
    pub range: (f64, f64),
    /// The colour scale.
    pub colors: ColorScale,
    /// Name of the colour bar.
    pub legend: &'a str,
    /// A field on the same grid whose zero level set is drawn as a black contour.
    pub contour: Option<&'a Grid>,
    /// Points drawn as small markers (e.g. training samples).
    pub points: &'a [(f64, f64)],
}

/// Draws a heat map with a colour bar to a PNG of `size` pixels.
pub fn heatmap(path: &Path, size: (u32, u32), h: &Heatmap) -> Result<(), BenchError> {
    let text = has_font();
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE)?;
    let (main, bar) = root.split_horizontally(size.0.saturating_sub(110));
    let g = h.grid;
    let mut builder = ChartBuilder::on(&main);
    builder.margin(12);
    if text {
        builder
            .caption(h.title, ("sans-serif", 20))
            .x_label_area_size(40)
            .y_label_area_size(50);
    }
    let mut chart = builder.build_cartesian_2d(g.x.0..g.x.1, g.y.0..g.y.1)?;
    if text {
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc(h.axes.0)
            .y_desc(h.axes.1)
            .label_style(("sans-serif", 14))
            .draw()?;
    }
    let (dx, dy) = ((g.x.1 - g.x.0) / g.nx as f64, (g.y.1 - g.y.0) / g.ny as f64);
    let span = (h.range.1 - h.range.0).max(1e-300);
    chart.draw_series((0..g.ny).flat_map(|iy| {
        (0..g.nx).map(move |ix| {
            let v = g.values[iy * g.nx + ix];
            let (x, y) = (g.x.0 + ix as f64 * dx, g.y.0 + iy as f64 * dy);
            Rectangle::new(
                [(x, y), (x + dx, y + dy)],
                h.colors.at((v - h.range.0) / span).filled(),
            )
        })
    }))?;
    if let Some(c) = h.contour {
        chart.draw_series(
            zero_contour(c)
                .into_iter()
                .map(|s| PathElement::new(s.to_vec(), BLACK.stroke_width(2))),
        )?;
    }
    chart.draw_series(
        h.points
            .iter()
            .map(|&(x, y)| Circle::new((x, y), 2, BLACK.mix(0.6).filled())),
    )?;
    // colour bar
    let mut bar_builder = ChartBuilder::on(&bar);
    bar_builder
        .margin_top(40)
        .margin_bottom(52)
        .margin_right(10);
    if text {
        bar_builder
            .y_label_area_size(50)
            .caption(h.legend, ("sans-serif", 14));
    }
    let mut bar_chart = bar_builder.build_cartesian_2d(0.0..1.0, h.range.0..h.range.1)?;
    if text {
        bar_chart
            .configure_mesh()
            .disable_mesh()
            .disable_x_axis()
            .label_style(("sans-serif", 12))
            .draw()?;
    }
    let steps = 100;
    bar_chart.draw_series((0..steps).map(|i| {
        let (a, b) = (i as f64 / steps as f64, (i + 1) as f64 / steps as f64);
        let (y0, y1) = (h.range.0 + a * span, h.range.0 + b * span);
        Rectangle::new([(0.0, y0), (1.0, y1)], h.colors.at(a).filled())
    }))?;
    root.present()?;
    Ok(())
}

/// The zero level set of `grid` as line segments: marching squares over the squares between
/// four neighbouring cell centres, each crossing interpolated linearly along its edge (so the
/// line follows the field between the samples instead of the cells' staircase). A saddle (the
/// corners alternate in sign) is resolved by the sign of the mean of its four corners. A value
/// `>= 0` is outside; squares with a non-finite corner are skipped.
pub fn zero_contour(grid: &Grid) -> Vec<[(f64, f64); 2]> {
    let (nx, ny) = (grid.nx, grid.ny);
    if nx < 2 || ny < 2 || grid.values.len() < nx * ny {
        return vec![];
    }
    let (dx, dy) = (
        (grid.x.1 - grid.x.0) / nx as f64,
        (grid.y.1 - grid.y.0) / ny as f64,
    );
    let at = |ix: usize, iy: usize| {
        (
            grid.x.0 + (ix as f64 + 0.5) * dx,
            grid.y.0 + (iy as f64 + 0.5) * dy,
        )
    };
    let mut segments = Vec::new();
    for iy in 0..ny - 1 {
        for ix in 0..nx - 1 {
            // corners counter-clockwise from the bottom left; edge e joins corners e and e + 1
            let corners = [(ix, iy), (ix + 1, iy), (ix + 1, iy + 1), (ix, iy + 1)];
            let v = corners.map(|(i, j)| grid.values[j * nx + i]);
            if v.iter().any(|x| !x.is_finite()) {
                continue;
            }
            let p = corners.map(|(i, j)| at(i, j));
            let outside = |k: usize| v[k % 4] >= 0.0;
            let cross = |e: usize| {
                let (a, b) = (e, (e + 1) % 4);
                let t = v[a] / (v[a] - v[b]);
                (
                    p[a].0 + t * (p[b].0 - p[a].0),
                    p[a].1 + t * (p[b].1 - p[a].1),
                )
            };
            let edges: Vec<usize> = (0..4).filter(|&e| outside(e) != outside(e + 1)).collect();
            // a contour that only touches a corner (a corner exactly at zero between two inside
            // neighbours) crosses both its edges at that corner: a point, not a segment
            let mut push = |s: [(f64, f64); 2]| {
                if (s[0].0 - s[1].0).abs() + (s[0].1 - s[1].1).abs() > 1e-12 * (dx + dy) {
                    segments.push(s);
                }
            };
            match edges.len() {
                2 => push([cross(edges[0]), cross(edges[1])]),
                4 => {
                    let centre_outside = v.iter().sum::<f64>() / 4.0 >= 0.0;
                    if centre_outside == outside(0) {
                        // corners 0 and 2 joined through the centre: cut off corners 1 and 3
                        push([cross(0), cross(1)]);
                        push([cross(2), cross(3)]);
                    } else {
                        push([cross(3), cross(0)]);
                        push([cross(1), cross(2)]);
                    }
                }
                _ => {}
            }
        }
    }
    segments
}

/// One series of a histogram.
#[derive(Debug, Clone)]
pub struct Series<'a> {
    /// Legend name.
    pub name: &'a str,
    /// The samples.
    pub values: &'a [f64],
}

/// Overlaid histograms (as step outlines of fractions per bin) over `[0, max]` in `bins` bins.
pub fn histograms(
    path: &Path,
    size: (u32, u32),
    title: &str,
    x_desc: &str,
    series: &[Series],
    max: f64,
    bins: usize,
) -> Result<(), BenchError> {
    let text = has_font();
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE)?;
    let width = max / bins as f64;
    let fractions: Vec<Vec<f64>> = series
        .iter()
        .map(|s| {
            let mut counts = vec![0.0; bins];
            for v in s.values {
                let b = ((v / width).floor().max(0.0) as usize).min(bins - 1);
                counts[b] += 1.0;
            }
            let total = s.values.len().max(1) as f64;
            counts.iter().map(|c| c / total).collect()
        })
        .collect();
    let top = fractions
        .iter()
        .flatten()
        .copied()
        .fold(0.0, f64::max)
        .max(1e-3)
        * 1.1;
    let mut builder = ChartBuilder::on(&root);
    builder.margin(15);
    if text {
        builder
            .caption(title, ("sans-serif", 20))
            .x_label_area_size(40)
            .y_label_area_size(60);
    }
    let mut chart = builder.build_cartesian_2d(0.0..max, 0.0..top)?;
    if text {
        chart
            .configure_mesh()
            .x_desc(x_desc)
            .y_desc("fraction of test configurations")
            .label_style(("sans-serif", 14))
            .draw()?;
    }
    let palette = [
        RGBColor(228, 26, 28),
        RGBColor(55, 126, 184),
        RGBColor(77, 175, 74),
        RGBColor(152, 78, 163),
        RGBColor(255, 127, 0),
    ];
    for (i, (s, f)) in series.iter().zip(&fractions).enumerate() {
        let color = palette[i % palette.len()];
        let mut outline = vec![(0.0, 0.0)];
        for (b, v) in f.iter().enumerate() {
            outline.push((b as f64 * width, *v));
            outline.push(((b + 1) as f64 * width, *v));
        }
        outline.push((max, 0.0));
        let drawn = chart.draw_series(std::iter::once(PathElement::new(
            outline,
            color.stroke_width(2),
        )))?;
        if text {
            drawn.label(s.name).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
        }
    }
    if text {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()?;
    }
    root.present()?;
    Ok(())
}

/// One line of a [`lines`] chart: `(x, y)` points in order.
pub struct Line<'a> {
    /// Legend name.
    pub name: &'a str,
    /// The points.
    pub points: &'a [(f64, f64)],
}

/// Lines over a shared x axis, y from 0 to the largest value (with a margin).
pub fn lines(
    path: &Path,
    size: (u32, u32),
    title: &str,
    (x_desc, y_desc): (&str, &str),
    series: &[Line],
) -> Result<(), BenchError> {
    let text = has_font();
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE)?;
    let all = || series.iter().flat_map(|s| s.points.iter());
    let x_max = all().map(|p| p.0).fold(1e-9, f64::max);
    let y_max = all()
        .map(|p| p.1)
        .filter(|y| y.is_finite())
        .fold(1e-9, f64::max)
        * 1.1;
    let mut builder = ChartBuilder::on(&root);
    builder.margin(15);
    if text {
        builder
            .caption(title, ("sans-serif", 20))
            .x_label_area_size(40)
            .y_label_area_size(60);
    }
    let mut chart = builder.build_cartesian_2d(0.0..x_max, 0.0..y_max)?;
    if text {
        chart
            .configure_mesh()
            .x_desc(x_desc)
            .y_desc(y_desc)
            .label_style(("sans-serif", 14))
            .draw()?;
    }
    let palette = [
        RGBColor(228, 26, 28),
        RGBColor(55, 126, 184),
        RGBColor(77, 175, 74),
        RGBColor(152, 78, 163),
        RGBColor(255, 127, 0),
    ];
    for (i, s) in series.iter().enumerate() {
        let color = palette[i % palette.len()];
        let points: Vec<(f64, f64)> = s
            .points
            .iter()
            .copied()
            .filter(|p| p.1.is_finite())
            .collect();
        let drawn = chart.draw_series(LineSeries::new(points, color.stroke_width(2)))?;
        if text {
            drawn.label(s.name).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
        }
    }
    if text {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()?;
    }
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colour_scales_hit_their_ends_and_clamp() {
        assert_eq!(VIRIDIS.at(0.0), RGBColor(68, 1, 84));
        assert_eq!(VIRIDIS.at(1.0), RGBColor(254, 232, 37));
        assert_eq!(VIRIDIS.at(7.0), VIRIDIS.at(1.0));
        assert_eq!(DIVERGING.at(0.5), RGBColor(247, 247, 247));
    }

    fn grid_of(n: usize, f: impl Fn(f64, f64) -> f64) -> Grid {
        let range = (-1.0, 1.0);
        Grid {
            x: range,
            y: range,
            nx: n,
            ny: n,
            values: Grid::centres(range, range, n, n)
                .into_iter()
                .map(|(x, y)| f(x, y))
                .collect(),
        }
    }

    #[test]
    fn the_contour_of_a_plane_lies_on_its_zero_line() {
        // the line runs through grid nodes (every node where y = x + 0.3): the case where
        // corners are exactly zero; inside the hull of the centres it runs from x = -0.95 to
        // x = 0.65, across 16 cells
        let grid = grid_of(20, |x, y| x - y + 0.3);
        let segments = zero_contour(&grid);
        let length: f64 = segments
            .iter()
            .map(|s| (s[0].0 - s[1].0).hypot(s[0].1 - s[1].1))
            .sum();
        assert!(
            (length - 1.6 * std::f64::consts::SQRT_2).abs() < 1e-9,
            "{} segments, length {length}",
            segments.len()
        );
        for s in &segments {
            for &(x, y) in s {
                assert!((x - y + 0.3).abs() < 1e-12, "({x}, {y}) is off the line");
            }
            // not a staircase: no segment is axis-parallel
            assert!((s[0].0 - s[1].0).abs() > 1e-9 && (s[0].1 - s[1].1).abs() > 1e-9);
        }
    }

    #[test]
    fn the_contour_of_a_circle_is_close_and_closed() {
        let n = 40;
        let grid = grid_of(n, |x, y| (x * x + y * y).sqrt() - 0.6);
        let segments = zero_contour(&grid);
        let h = 2.0 / n as f64;
        let mut length = 0.0;
        for s in &segments {
            for &(x, y) in s {
                let r = (x * x + y * y).sqrt();
                assert!((r - 0.6).abs() < h * h, "r = {r}");
            }
            length += ((s[0].0 - s[1].0).powi(2) + (s[0].1 - s[1].1).powi(2)).sqrt();
        }
        let circumference = 2.0 * std::f64::consts::PI * 0.6;
        assert!(
            (length - circumference).abs() < 0.01 * circumference,
            "{length}"
        );
        // closed: every end point is shared by exactly two segments
        let key = |(x, y): (f64, f64)| ((x * 1e9).round() as i64, (y * 1e9).round() as i64);
        let mut ends = std::collections::HashMap::new();
        for s in &segments {
            for &p in s {
                *ends.entry(key(p)).or_insert(0) += 1;
            }
        }
        assert!(ends.values().all(|&c| c == 2), "open contour");
    }

    #[test]
    fn saddles_follow_the_centre_and_nothing_crosses_an_unsigned_square() {
        // corners of one square: + - + - (bottom left, bottom right, top right, top left)
        let saddle = |centre_high: bool| Grid {
            x: (0.0, 2.0),
            y: (0.0, 2.0),
            nx: 2,
            ny: 2,
            values: if centre_high {
                vec![1.0, -0.5, -0.5, 1.0]
            } else {
                vec![0.5, -1.0, -1.0, 0.5]
            },
        };
        // values are row-major: [bl, br, tl, tr]; bl and tr positive in both
        let high = zero_contour(&saddle(true));
        let low = zero_contour(&saddle(false));
        assert_eq!((high.len(), low.len()), (2, 2));
        assert_ne!(high, low);
        let all_positive = Grid {
            values: vec![1.0; 4],
            ..saddle(true)
        };
        assert!(zero_contour(&all_positive).is_empty());
    }

    #[test]
    fn figures_are_written() {
        let dir = tempfile::tempdir().unwrap();
        let (nx, ny) = (20, 10);
        let centres = Grid::centres((-1.0, 1.0), (0.0, 1.0), nx, ny);
        let grid = Grid {
            x: (-1.0, 1.0),
            y: (0.0, 1.0),
            nx,
            ny,
            values: centres.iter().map(|(x, y)| x - y + 0.3).collect(),
        };
        let path = dir.path().join("h.png");
        heatmap(
            &path,
            (400, 300),
            &Heatmap {
                title: "t",
                axes: ("x", "y"),
                grid: &grid,
                range: (-2.0, 2.0),
                colors: DIVERGING,
                legend: "v",
                contour: Some(&grid),
                points: &[(0.0, 0.5)],
            },
        )
        .unwrap();
        assert!(std::fs::metadata(&path).unwrap().len() > 1000);
        let path = dir.path().join("hist.png");
        histograms(
            &path,
            (400, 300),
            "t",
            "x",
            &[Series {
                name: "a",
                values: &[0.1, 0.2, 0.2, 0.9],
            }],
            1.0,
            10,
        )
        .unwrap();
        assert!(std::fs::metadata(&path).unwrap().len() > 1000);
    }
}
