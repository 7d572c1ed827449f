//! Charts for reports and training logs, drawn with `plotters` in DejaVu Sans (embedded
//! at build time from Debian's fonts-dejavu-core, which `scripts/setup.sh` installs), so
//! the PNGs need no font on the machine that writes them. A leaf: the benchmark report
//! (`bench::plot`) and the training loss curve (`learn::train`) use it.

use image::RgbImage;
use plotters::prelude::*;
use plotters::style::FontStyle;

static DEJAVU_SANS: &[u8] = include_bytes!("/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf");
const FONT: &str = "dejavu-sans";

#[derive(Debug, thiserror::Error)]
#[error("drawing a chart: {0}")]
pub struct ChartError(pub String);

fn err(e: impl std::fmt::Display) -> ChartError {
    ChartError(e.to_string())
}

fn register() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The bytes are a valid font (a build input); a failure would show as missing
        // text, never as a crash.
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, DEJAVU_SANS);
    });
}

fn font(size: f64) -> TextStyle<'static> {
    register();
    (FONT, size).into_font().color(&BLACK)
}

/// An RGB colour of a series.
pub type Colour = [u8; 3];

pub const PALETTE: [Colour; 6] = [[40, 110, 200], [230, 140, 30], [60, 160, 70], [200, 50, 60], [140, 90, 180], [120, 120, 120]];

fn rgb(c: Colour) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

fn to_image(buf: Vec<u8>, w: u32, h: u32) -> Result<RgbImage, ChartError> {
    RgbImage::from_raw(w, h, buf).ok_or_else(|| err("buffer size"))
}

/// Grouped bars: for each group (x axis), one bar per series (`values[g]`, None: no
/// bar), values in 0..`y_max`, each labelled with its value.
pub fn bars(
    title: &str,
    groups: &[String],
    series: &[(String, Colour, Vec<Option<f64>>)],
    y_label: &str,
    y_max: f64,
    size: (u32, u32),
) -> Result<RgbImage, ChartError> {
    let with: Vec<ErrorSeries> = series.iter().map(|(n, c, v)| (n.clone(), *c, v.iter().map(|x| x.map(|x| (x, 0.0))).collect())).collect();
    bars_with_errors(title, groups, &with, y_label, y_max, size)
}

/// One series of `bars_with_errors`: its name, colour and per group (value, error).
pub type ErrorSeries = (String, Colour, Vec<Option<(f64, f64)>>);

/// `bars` with an error bar of +- the second value on each bar (none when it is 0).
pub fn bars_with_errors(
    title: &str,
    groups: &[String],
    series: &[ErrorSeries],
    y_label: &str,
    y_max: f64,
    (w, h): (u32, u32),
) -> Result<RgbImage, ChartError> {
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let n = series.len().max(1) as f64;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, font(18.0))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..groups.len().max(1) as f64, 0.0..y_max * 1.3)
            .map_err(err)?;
        let gs = groups.to_vec();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(groups.len().max(1) * 2 + 1)
            .x_label_formatter(&|x| {
                let k = x.floor() as usize;
                if (x - k as f64 - 0.5).abs() < 1e-6 { gs.get(k).cloned().unwrap_or_default() } else { String::new() }
            })
            .y_desc(y_label)
            .y_label_formatter(&|y| format!("{y:.0}"))
            .label_style(font(13.0))
            .axis_desc_style(font(14.0))
            .draw()
            .map_err(err)?;
        for (si, (name, c, values)) in series.iter().enumerate() {
            let col = rgb(*c);
            let bw = 0.8 / n;
            let at = |g: usize| g as f64 + 0.1 + si as f64 * bw;
            let present: Vec<(usize, f64, f64)> = values.iter().enumerate().filter_map(|(g, v)| v.map(|(v, e)| (g, v, e))).collect();
            let rects: Vec<_> =
                present.iter().map(|&(g, v, _)| Rectangle::new([(at(g), 0.0), (at(g) + bw * 0.9, v)], col.filled())).collect();
            chart
                .draw_series(rects)
                .map_err(err)?
                .label(name.clone())
                .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 10, y + 5)], col.filled()));
            let whiskers: Vec<_> = present
                .iter()
                .filter(|p| p.2 > 0.0)
                .map(|&(g, v, e)| {
                    let x = at(g) + bw * 0.45;
                    PathElement::new(vec![(x, (v - e).max(0.0)), (x, v + e)], BLACK.stroke_width(2))
                })
                .collect();
            chart.draw_series(whiskers).map_err(err)?;
            let labels: Vec<_> = present
                .iter()
                .map(|&(g, v, e)| Text::new(format!("{v:.0}"), (at(g) + 0.2 * bw, v + e + y_max * 0.06), font(11.0)))
                .collect();
            chart.draw_series(labels).map_err(err)?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font(font(12.0))
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(err)?;
        root.present().map_err(err)?;
    }
    to_image(buf, w, h)
}

/// Line series over a shared x axis; `points` series drawn as dots (sparse values such
/// as a validation loss), the others as lines. `log_y` for losses.
pub struct Series {
    pub name: String,
    pub colour: Colour,
    pub points: Vec<(f64, f64)>,
    pub dots: bool,
}

/// How the y axis is laid out.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum YAxis {
    /// Logarithmic, over the data (losses).
    Log,
    /// Linear over this fixed range (rates).
    Fixed(f64, f64),
}

/// An x-axis tick label: whole numbers over a wide axis (iterations), two decimals
/// without trailing zeros over a narrow one, where ticks fall between whole numbers
/// (dagger.png's compute hours: 1.2-4 h read "2, 2, 3, 3" with whole numbers).
fn x_tick(x: f64, span: f64) -> String {
    if span >= 20.0 {
        return format!("{x:.0}");
    }
    let s = format!("{x:.2}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" { "0".into() } else { s.into() }
}

pub fn lines(title: &str, x_label: &str, y_label: &str, series: &[Series], y: YAxis, (w, h): (u32, u32)) -> Result<RgbImage, ChartError> {
    let log_y = y == YAxis::Log;
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let all: Vec<(f64, f64)> = series
            .iter()
            .flat_map(|s| s.points.iter().copied())
            .filter(|p| p.0.is_finite() && p.1.is_finite() && (!log_y || p.1 > 0.0))
            .collect();
        let (x0, x1) = all.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
        let (y0, y1) = all.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.1), b.max(p.1)));
        let (x0, x1) = if all.is_empty() {
            (0.0, 1.0)
        } else if x1 > x0 {
            (x0, x1)
        } else {
            (x0 - 1.0, x0 + 1.0)
        };
        let (y0, y1) = if all.is_empty() {
            (0.1, 1.0)
        } else if y1 > y0 {
            (y0, y1)
        } else {
            (y0 * 0.5, y0 * 1.5 + 1e-9)
        };
        let mut b = ChartBuilder::on(&root);
        b.caption(title, font(18.0)).margin(10).x_label_area_size(35).y_label_area_size(60);
        macro_rules! draw {
            ($chart:expr) => {{
                let mut chart = $chart;
                chart
                    .configure_mesh()
                    .x_desc(x_label)
                    .y_desc(y_label)
                    .x_label_formatter(&|x| x_tick(*x, x1 - x0))
                    .y_label_formatter(&|y| if y.abs() >= 10.0 || *y == 0.0 { format!("{y:.0}") } else { format!("{y:.2}") })
                    .label_style(font(13.0))
                    .axis_desc_style(font(14.0))
                    .draw()
                    .map_err(err)?;
                for s in series {
                    let col = rgb(s.colour);
                    let pts: Vec<(f64, f64)> =
                        s.points.iter().copied().filter(|p| p.0.is_finite() && p.1.is_finite() && (!log_y || p.1 > 0.0)).collect();
                    if s.dots {
                        chart
                            .draw_series(pts.iter().map(|&p| Circle::new(p, 4, col.filled())))
                            .map_err(err)?
                            .label(s.name.clone())
                            .legend(move |(x, y)| Circle::new((x + 5, y), 4, col.filled()));
                    } else {
                        chart
                            .draw_series(LineSeries::new(pts, col.stroke_width(2)))
                            .map_err(err)?
                            .label(s.name.clone())
                            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 12, y)], col.stroke_width(2)));
                    }
                }
                chart
                    .configure_series_labels()
                    .position(SeriesLabelPosition::UpperRight)
                    .label_font(font(12.0))
                    .background_style(WHITE.mix(0.8))
                    .border_style(BLACK)
                    .draw()
                    .map_err(err)?;
            }};
        }
        match y {
            YAxis::Log => draw!(b.build_cartesian_2d(x0..x1, (y0 * 0.9..y1 * 1.1).log_scale()).map_err(err)?),
            YAxis::Fixed(lo, hi) => draw!(b.build_cartesian_2d(x0..x1, lo..hi).map_err(err)?),
        }
        root.present().map_err(err)?;
    }
    to_image(buf, w, h)
}

/// `text` drawn onto `img` at pixel (x, y) (top left), in `size` px.
pub fn text(img: &mut RgbImage, x: i32, y: i32, text: &str, size: f64) -> Result<(), ChartError> {
    let (w, h) = img.dimensions();
    let backend = BitMapBackend::with_buffer(img.as_mut(), (w, h));
    let root = backend.into_drawing_area();
    root.draw(&Text::new(text.to_string(), (x, y), font(size))).map_err(err)?;
    root.present().map_err(err)
}

/// Writes `img` as PNG at `path` atomically.
pub fn save(img: &RgbImage, path: &std::path::Path) -> Result<(), ChartError> {
    let tmp = path.with_extension("partial.png");
    img.save(&tmp).map_err(|e| err(format!("{}: {e}", tmp.display())))?;
    std::fs::rename(&tmp, path).map_err(|e| err(format!("{}: {e}", path.display())))
}

#[cfg(test)]
mod tests {
    use super::x_tick;

    #[test]
    fn narrow_x_axes_label_their_ticks_with_the_decimals_that_tell_them_apart() {
        // dagger.png's compute axis (1.2-4 h) used to read "2, 2, 3, 3".
        let labels: Vec<String> = [1.5, 2.0, 2.25, 2.5, 3.75].iter().map(|&x| x_tick(x, 2.8)).collect();
        assert_eq!(labels, ["1.5", "2", "2.25", "2.5", "3.75"]);
        assert_eq!((x_tick(-0.001, 2.0), x_tick(0.0, 2.0)), ("0".to_string(), "0".to_string()));
        // Iterations stay whole numbers.
        assert_eq!((x_tick(400.0, 2000.0), x_tick(1250.4, 2000.0)), ("400".to_string(), "1250".to_string()));
    }
}
