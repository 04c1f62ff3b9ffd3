//! Learning curves as PNG (plotters, bitmap backend, with the DejaVu Sans font shipped in
//! `assets/fonts/` compiled in, so no system font library is needed).

use std::path::Path;
use std::sync::Once;

use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::run::{RunError, write_atomic};

static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The embedded font is a valid TrueType file: registration cannot fail at run time.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// One curve: a label, and `(episodes, value)` points.
#[derive(Clone, Debug)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// Points, in episode order.
    pub points: Vec<(f64, f64)>,
    /// Optional lower and upper band (a 95% CI over seeds), same x as `points`.
    pub band: Option<Vec<(f64, f64)>>,
    /// Palette index (the same variant keeps its colour across figures); `None`: by position.
    pub colour: Option<usize>,
}

/// A horizontal reference line.
#[derive(Clone, Debug)]
pub struct Reference {
    /// Legend label.
    pub label: String,
    /// Its value.
    pub value: f64,
}

/// One panel of a figure.
#[derive(Clone, Debug)]
pub struct Panel {
    /// Title above the panel.
    pub title: String,
    /// Y-axis label.
    pub y_label: String,
    /// Y range.
    pub y_range: (f64, f64),
    /// Curves.
    pub series: Vec<Series>,
    /// Reference lines.
    pub references: Vec<Reference>,
}

const COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
];
const REF_COLOURS: [RGBColor; 2] = [RGBColor(120, 120, 120), RGBColor(0, 0, 0)];

/// Draw the panels side by side into a PNG at `path` (written atomically), x = training
/// episodes.
pub fn draw_panels(path: &Path, title: &str, panels: &[Panel]) -> Result<(), RunError> {
    register_font();
    let (w, h) = (640 * panels.len().max(1) as u32, 480u32);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    let plot_err = |e: String| RunError::Io {
        path: path.to_path_buf(),
        what: "cannot draw plot",
        source: std::io::Error::other(e),
    };
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(e.to_string()))?;
        let root = root
            .titled(title, ("sans-serif", 22))
            .map_err(|e| plot_err(e.to_string()))?;
        let areas = root.split_evenly((1, panels.len().max(1)));
        for (panel, area) in panels.iter().zip(areas.iter()) {
            draw_panel(area, panel).map_err(plot_err)?;
        }
        root.present().map_err(|e| plot_err(e.to_string()))?;
    }
    let img = image::RgbImage::from_raw(w, h, buf).expect("buffer sized w*h*3");
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|e| plot_err(e.to_string()))?;
    write_atomic(path, &png)
}

fn draw_panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    p: &Panel,
) -> Result<(), String> {
    let x_max = p
        .series
        .iter()
        .flat_map(|s| s.points.iter().map(|q| q.0))
        .fold(1.0f64, f64::max);
    let mut chart = ChartBuilder::on(area)
        .caption(&p.title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(56)
        .build_cartesian_2d(0f64..x_max, p.y_range.0..p.y_range.1)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc("training episodes")
        .y_desc(&p.y_label)
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(|e| e.to_string())?;
    for (i, s) in p.series.iter().enumerate() {
        let colour = COLOURS[s.colour.unwrap_or(i) % COLOURS.len()];
        if let Some(band) = &s.band {
            let mut poly: Vec<(f64, f64)> =
                s.points.iter().zip(band).map(|(q, b)| (q.0, b.1)).collect();
            poly.extend(s.points.iter().zip(band).rev().map(|(q, b)| (q.0, b.0)));
            chart
                .draw_series(std::iter::once(Polygon::new(poly, colour.mix(0.2))))
                .map_err(|e| e.to_string())?;
        }
        chart
            .draw_series(LineSeries::new(
                s.points.iter().copied(),
                colour.stroke_width(2),
            ))
            .map_err(|e| e.to_string())?
            .label(&s.label)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], colour.stroke_width(2)));
    }
    for (i, r) in p.references.iter().enumerate() {
        let colour = REF_COLOURS[i % REF_COLOURS.len()];
        let style = ShapeStyle::from(colour).stroke_width(1);
        chart
            .draw_series(DashedLineSeries::new(
                [(0.0, r.value), (x_max, r.value)],
                6,
                4,
                style,
            ))
            .map_err(|e| e.to_string())?
            .label(format!("{} ({:.2})", r.label, r.value))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], style));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(200, 200, 200))
        .position(SeriesLabelPosition::UpperRight)
        .label_font(("sans-serif", 13))
        .draw()
        .map_err(|e| e.to_string())?;
    Ok(())
}

/// One bar: a label, a value and an optional 95% CI half-width (drawn as an error bar).
#[derive(Clone, Debug)]
pub struct Bar {
    /// Label under the bar.
    pub label: String,
    /// Height.
    pub value: f64,
    /// Half-width of the error bar.
    pub ci95: Option<f64>,
    /// Palette index, as [`Series::colour`].
    pub colour: Option<usize>,
}

/// One panel of a bar figure.
#[derive(Clone, Debug)]
pub struct BarPanel {
    /// Title above the panel.
    pub title: String,
    /// Y-axis label.
    pub y_label: String,
    /// Y range.
    pub y_range: (f64, f64),
    /// The bars, left to right.
    pub bars: Vec<Bar>,
    /// Reference lines.
    pub references: Vec<Reference>,
}

/// Draw bar panels side by side into a PNG at `path` (written atomically).
pub fn bar_panels(path: &Path, title: &str, panels: &[BarPanel]) -> Result<(), RunError> {
    register_font();
    let (w, h) = (560 * panels.len().max(1) as u32, 480u32);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    let plot_err = |e: String| RunError::Io {
        path: path.to_path_buf(),
        what: "cannot draw plot",
        source: std::io::Error::other(e),
    };
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(e.to_string()))?;
        let root = root
            .titled(title, ("sans-serif", 22))
            .map_err(|e| plot_err(e.to_string()))?;
        let areas = root.split_evenly((1, panels.len().max(1)));
        for (panel, area) in panels.iter().zip(areas.iter()) {
            draw_bar_panel(area, panel).map_err(plot_err)?;
        }
        root.present().map_err(|e| plot_err(e.to_string()))?;
    }
    let img = image::RgbImage::from_raw(w, h, buf).expect("buffer sized w*h*3");
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|e| plot_err(e.to_string()))?;
    write_atomic(path, &png)
}

fn draw_bar_panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    p: &BarPanel,
) -> Result<(), String> {
    let n = p.bars.len().max(1);
    let labels: Vec<String> = p.bars.iter().map(|b| b.label.clone()).collect();
    let mut chart = ChartBuilder::on(area)
        .caption(&p.title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(56)
        .build_cartesian_2d(-0.5f64..(n as f64 - 0.5), p.y_range.0..p.y_range.1)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(n)
        .x_label_formatter(&|x| {
            let i = x.round();
            if (x - i).abs() < 1e-6 && i >= 0.0 {
                labels.get(i as usize).cloned().unwrap_or_default()
            } else {
                String::new()
            }
        })
        .y_desc(&p.y_label)
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(|e| e.to_string())?;
    for (i, b) in p.bars.iter().enumerate() {
        let colour = COLOURS[b.colour.unwrap_or(i) % COLOURS.len()];
        let x = i as f64;
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(x - 0.3, p.y_range.0), (x + 0.3, b.value)],
                colour.mix(0.8).filled(),
            )))
            .map_err(|e| e.to_string())?;
        if let Some(c) = b.ci95 {
            let style = ShapeStyle::from(BLACK).stroke_width(2);
            let (lo, hi) = (b.value - c, b.value + c);
            chart
                .draw_series([
                    PathElement::new([(x, lo), (x, hi)], style),
                    PathElement::new([(x - 0.08, lo), (x + 0.08, lo)], style),
                    PathElement::new([(x - 0.08, hi), (x + 0.08, hi)], style),
                ])
                .map_err(|e| e.to_string())?;
        }
    }
    for (i, r) in p.references.iter().enumerate() {
        let colour = REF_COLOURS[i % REF_COLOURS.len()];
        let style = ShapeStyle::from(colour).stroke_width(1);
        chart
            .draw_series(DashedLineSeries::new(
                [(-0.5, r.value), (n as f64 - 0.5, r.value)],
                6,
                4,
                style,
            ))
            .map_err(|e| e.to_string())?
            .label(format!("{} ({:.2})", r.label, r.value))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], style));
    }
    if !p.references.is_empty() {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(200, 200, 200))
            .position(SeriesLabelPosition::UpperRight)
            .label_font(("sans-serif", 13))
            .draw()
            .map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// The standard learning-curve figure of a run: success rate and mean steps against episodes,
/// with the random-policy and known-target references as dashed lines.
pub fn learning_curve(
    path: &Path,
    title: &str,
    points: &[(f64, f64, f64)],
    random: (f64, f64),
    optimal_steps: f64,
) -> Result<(), RunError> {
    let success = Series {
        label: "agent".into(),
        points: points.iter().map(|p| (p.0, p.1)).collect(),
        band: None,
        colour: None,
    };
    let steps = Series {
        label: "agent".into(),
        points: points.iter().map(|p| (p.0, p.2)).collect(),
        band: None,
        colour: None,
    };
    draw_panels(
        path,
        title,
        &[
            Panel {
                title: "success rate".into(),
                y_label: "success rate".into(),
                y_range: (0.0, 1.05),
                series: vec![success],
                references: vec![
                    Reference {
                        label: "random policy".into(),
                        value: random.0,
                    },
                    Reference {
                        label: "known target".into(),
                        value: 1.0,
                    },
                ],
            },
            Panel {
                title: "mean steps to target (failures = 25)".into(),
                y_label: "steps".into(),
                y_range: (0.0, 26.0),
                series: vec![steps],
                references: vec![
                    Reference {
                        label: "random policy".into(),
                        value: random.1,
                    },
                    Reference {
                        label: "known target".into(),
                        value: optimal_steps,
                    },
                ],
            },
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bars_are_drawn_with_their_error_bars() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("bars.png");
        let bar = |l: &str, v: f64| Bar {
            label: l.into(),
            value: v,
            ci95: Some(0.05),
            colour: None,
        };
        let panel = BarPanel {
            title: "final".into(),
            y_label: "success".into(),
            y_range: (0.0, 1.0),
            bars: vec![bar("cawm", 0.6), bar("byol", 0.3)],
            references: vec![Reference {
                label: "random".into(),
                value: 0.11,
            }],
        };
        bar_panels(&p, "test", &[panel]).unwrap();
        let img = image::open(&p).unwrap().into_rgb8();
        assert_eq!(img.dimensions(), (560, 480));
        let coloured = img.pixels().filter(|px| px.0 != [255, 255, 255]).count();
        assert!(coloured > 5000, "bars drawn ({coloured} px)");
    }

    #[test]
    fn learning_curve_writes_a_png_with_ink_on_it() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("curve.png");
        let pts: Vec<(f64, f64, f64)> = (0..20)
            .map(|i| (i as f64 * 10.0, i as f64 / 20.0, 25.0 - i as f64))
            .collect();
        learning_curve(&p, "test run", &pts, (0.1, 23.5), 3.5).unwrap();
        let img = image::open(&p).unwrap().into_rgb8();
        assert_eq!(img.dimensions(), (1280, 480));
        let blue = img.pixels().filter(|px| px.0 == [31, 119, 180]).count();
        assert!(blue > 200, "the curve is drawn ({blue} px)");
        let dark = img
            .pixels()
            .filter(|px| px.0.iter().all(|&c| c < 60))
            .count();
        assert!(dark > 500, "text and axes are drawn ({dark} px)");
    }
}
