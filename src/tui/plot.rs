//! Terminal plots shared by the Runs, History and Compare tabs: a braille trajectory canvas
//! with equal axis scale and a legend (evo's `xy`/`xz`/`yz` plot modes), and one-line
//! sparkline text for table cells.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::style::{Color, Style};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::canvas::{Canvas, Line as CanvasLine, Points};
use ratatui::widgets::{Block, Borders, Paragraph, Widget};

/// The plane a 3-D trajectory is projected on (evo's plot modes); `p` cycles them.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum PlotPlane {
    /// Horizontal axis x, vertical axis y.
    #[default]
    Xy,
    /// Horizontal axis x, vertical axis z.
    Xz,
    /// Horizontal axis y, vertical axis z.
    Yz,
}

impl PlotPlane {
    /// The next plane in the cycle xy → xz → yz → xy.
    pub fn next(self) -> PlotPlane {
        match self {
            PlotPlane::Xy => PlotPlane::Xz,
            PlotPlane::Xz => PlotPlane::Yz,
            PlotPlane::Yz => PlotPlane::Xy,
        }
    }

    /// The plane's name as evo spells it (`xy`, `xz`, `yz`).
    pub fn label(self) -> &'static str {
        match self {
            PlotPlane::Xy => "xy",
            PlotPlane::Xz => "xz",
            PlotPlane::Yz => "yz",
        }
    }

    /// The (horizontal, vertical) coordinates of a 3-D point in this plane.
    pub fn project(self, point: [f64; 3]) -> (f64, f64) {
        match self {
            PlotPlane::Xy => (point[0], point[1]),
            PlotPlane::Xz => (point[0], point[2]),
            PlotPlane::Yz => (point[1], point[2]),
        }
    }
}

/// One named, coloured trajectory (positions in metres) of a [`TrajectoryPlot`].
#[derive(Clone, Debug)]
pub struct PlotSeries<'a> {
    /// Legend name ("ground truth", "run 12").
    pub name: &'a str,
    /// Positions in order of time.
    pub points: &'a [[f64; 3]],
    /// One of the 16 named ANSI colours.
    pub color: Color,
}

/// A braille canvas of trajectories projected on one plane, with equal scale on both axes,
/// a title, and a legend line at the bottom naming every series in its colour.
#[derive(Clone, Debug)]
pub struct TrajectoryPlot<'a> {
    /// The series, drawn in order (later ones on top).
    pub series: Vec<PlotSeries<'a>>,
    /// The projection plane.
    pub plane: PlotPlane,
    /// The block title.
    pub title: &'a str,
}

/// Axis bounds of the plot area: equal metres per braille dot on both axes, centred on the
/// data. A braille cell has 2×4 dots and a terminal cell is about twice as tall as wide, so a
/// dot is square when `x_span / columns == y_span / (2 · rows)`.
pub fn equal_scale_bounds(
    points: impl Iterator<Item = (f64, f64)>,
    columns: u16,
    rows: u16,
) -> Option<([f64; 2], [f64; 2])> {
    let mut min = [f64::INFINITY; 2];
    let mut max = [f64::NEG_INFINITY; 2];
    for (x, y) in points.filter(|(x, y)| x.is_finite() && y.is_finite()) {
        min = [min[0].min(x), min[1].min(y)];
        max = [max[0].max(x), max[1].max(y)];
    }
    if !(min[0].is_finite() && columns > 0 && rows > 0) {
        return None;
    }
    let width = f64::from(columns);
    let height = 2.0 * f64::from(rows);
    let span_x = max[0] - min[0];
    let span_y = max[1] - min[1];
    // 5% margin so the curve does not touch the border; 1 mm floor for a single point.
    let metres_per_unit = (span_x / width).max(span_y / height).max(1e-3) * 1.05;
    let centre = [(min[0] + max[0]) / 2.0, (min[1] + max[1]) / 2.0];
    let half_x = metres_per_unit * width / 2.0;
    let half_y = metres_per_unit * height / 2.0;
    Some((
        [centre[0] - half_x, centre[0] + half_x],
        [centre[1] - half_y, centre[1] + half_y],
    ))
}

impl Widget for TrajectoryPlot<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let title = format!(" {} [{}] ", self.title, self.plane.label());
        let block = Block::default().borders(Borders::ALL).title(title);
        let inner = block.inner(area);
        block.render(area, buf);
        if inner.width == 0 || inner.height == 0 {
            return;
        }
        let legend_rows = u16::from(inner.height >= 3);
        let canvas_area = Rect {
            height: inner.height - legend_rows,
            ..inner
        };
        let legend_area = Rect {
            y: inner.y + canvas_area.height,
            height: legend_rows,
            ..inner
        };
        let plane = self.plane;
        let projected: Vec<(Color, Vec<(f64, f64)>)> = self
            .series
            .iter()
            .map(|series| {
                let points = series
                    .points
                    .iter()
                    .map(|point| plane.project(*point))
                    .filter(|(x, y)| x.is_finite() && y.is_finite())
                    .collect();
                (series.color, points)
            })
            .collect();
        let bounds = equal_scale_bounds(
            projected
                .iter()
                .flat_map(|(_, points)| points.iter().copied()),
            canvas_area.width,
            canvas_area.height,
        );
        match bounds {
            Some((x_bounds, y_bounds)) => {
                Canvas::default()
                    .marker(Marker::Braille)
                    .x_bounds(x_bounds)
                    .y_bounds(y_bounds)
                    .paint(|context| {
                        for (color, points) in &projected {
                            if points.len() == 1 {
                                context.draw(&Points {
                                    coords: points,
                                    color: *color,
                                });
                            }
                            for pair in points.windows(2) {
                                context.draw(&CanvasLine::new(
                                    pair[0].0, pair[0].1, pair[1].0, pair[1].1, *color,
                                ));
                            }
                        }
                    })
                    .render(canvas_area, buf);
            }
            None => {
                Paragraph::new("no positions").render(canvas_area, buf);
            }
        }
        if legend_rows > 0 {
            let mut spans = Vec::new();
            for series in &self.series {
                if !spans.is_empty() {
                    spans.push(Span::raw("  "));
                }
                spans.push(Span::styled("━ ", Style::default().fg(series.color)));
                spans.push(Span::raw(series.name));
            }
            Paragraph::new(Line::from(spans)).render(legend_area, buf);
        }
    }
}

/// The eight sparkline levels, lowest first.
const SPARK_LEVELS: [char; 8] = ['▁', '▂', '▃', '▄', '▅', '▆', '▇', '█'];

/// A one-line sparkline of `values` at most `width` characters wide: values are split into
/// `width` consecutive buckets and each bucket shows its maximum (so spikes survive), scaled
/// between the minimum and maximum of all finite values. Non-finite buckets are spaces; a flat
/// series is drawn at the lowest level. Fewer values than `width` give one character each.
pub fn sparkline_text(values: &[f64], width: usize) -> String {
    if width == 0 || values.is_empty() {
        return String::new();
    }
    let buckets = width.min(values.len());
    let bucket_max: Vec<f64> = (0..buckets)
        .map(|bucket| {
            let start = bucket * values.len() / buckets;
            let end = ((bucket + 1) * values.len() / buckets).max(start + 1);
            values[start..end]
                .iter()
                .copied()
                .filter(|value| value.is_finite())
                .fold(f64::NAN, f64::max)
        })
        .collect();
    let finite = || bucket_max.iter().copied().filter(|value| value.is_finite());
    let low = finite().fold(f64::INFINITY, f64::min);
    let high = finite().fold(f64::NEG_INFINITY, f64::max);
    bucket_max
        .iter()
        .map(|value| {
            if !value.is_finite() {
                return ' ';
            }
            let span = high - low;
            let level = if span > 0.0 {
                ((value - low) / span * 7.0).round() as usize
            } else {
                0
            };
            SPARK_LEVELS[level.min(7)]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use ratatui::backend::TestBackend;
    use ratatui::Terminal;

    #[test]
    fn plane_cycles_and_projects() {
        assert_eq!(PlotPlane::Xy.next(), PlotPlane::Xz);
        assert_eq!(PlotPlane::Xz.next(), PlotPlane::Yz);
        assert_eq!(PlotPlane::Yz.next(), PlotPlane::Xy);
        assert_eq!(PlotPlane::Xz.project([1.0, 2.0, 3.0]), (1.0, 3.0));
        assert_eq!(PlotPlane::Yz.project([1.0, 2.0, 3.0]), (2.0, 3.0));
        assert_eq!(PlotPlane::Yz.label(), "yz");
    }

    #[test]
    fn sparkline_scales_min_to_max() {
        assert_eq!(sparkline_text(&[0.0, 1.0, 2.0, 7.0], 10), "▁▂▃█");
        assert_eq!(sparkline_text(&[3.0, 3.0], 5), "▁▁");
        assert_eq!(sparkline_text(&[], 5), "");
        assert_eq!(sparkline_text(&[1.0], 0), "");
        assert_eq!(sparkline_text(&[1.0, f64::NAN, 2.0], 3), "▁ █");
    }

    #[test]
    fn sparkline_downsamples_by_max_so_spikes_survive() {
        let mut values = vec![1.0; 100];
        values[37] = 9.0;
        let text = sparkline_text(&values, 10);
        assert_eq!(text.chars().count(), 10);
        assert_eq!(text, "▁▁▁█▁▁▁▁▁▁");
    }

    #[test]
    fn equal_scale_gives_square_dots() {
        let points = [(0.0, 0.0), (4.0, 1.0)];
        let (x, y) = equal_scale_bounds(points.iter().copied(), 40, 10).expect("has points");
        let per_column = (x[1] - x[0]) / 40.0;
        let per_half_row = (y[1] - y[0]) / 20.0;
        assert!((per_column - per_half_row).abs() < 1e-12);
        assert!(x[0] < 0.0 && x[1] > 4.0 && y[0] < 0.0 && y[1] > 1.0);
        assert!(equal_scale_bounds(std::iter::empty(), 40, 10).is_none());
    }

    #[test]
    fn plot_draws_both_series_in_their_colours_and_the_legend() {
        let truth: Vec<[f64; 3]> = (0..50)
            .map(|i| {
                let angle = f64::from(i) / 49.0 * std::f64::consts::TAU;
                [angle.cos(), angle.sin(), 0.0]
            })
            .collect();
        let estimate: Vec<[f64; 3]> = truth
            .iter()
            .map(|p| [p[0] * 0.5, p[1] * 0.5, 0.0])
            .collect();
        let mut terminal = Terminal::new(TestBackend::new(40, 12)).expect("test backend");
        terminal
            .draw(|frame| {
                frame.render_widget(
                    TrajectoryPlot {
                        series: vec![
                            PlotSeries {
                                name: "ground truth",
                                points: &truth,
                                color: Color::DarkGray,
                            },
                            PlotSeries {
                                name: "estimate",
                                points: &estimate,
                                color: Color::Cyan,
                            },
                        ],
                        plane: PlotPlane::Xy,
                        title: "trajectory",
                    },
                    frame.area(),
                )
            })
            .expect("draws");
        let buffer = terminal.backend().buffer();
        let cells = buffer.content();
        let braille = |color: Color| {
            cells
                .iter()
                .filter(|cell| {
                    cell.fg == color
                        && cell
                            .symbol()
                            .chars()
                            .next()
                            .is_some_and(|c| ('\u{2801}'..='\u{28ff}').contains(&c))
                })
                .count()
        };
        assert!(braille(Color::DarkGray) > 10);
        assert!(braille(Color::Cyan) > 5);
        let text: String = cells.iter().map(|cell| cell.symbol()).collect();
        assert!(text.contains("trajectory [xy]"));
        assert!(text.contains("━ ground truth"));
        assert!(text.contains("━ estimate"));
    }
}
