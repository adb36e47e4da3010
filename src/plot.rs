//! Time-series plots (PNG and SVG) for the paper's Figs. 5-10 and 13-15.
use std::path::Path;

use anyhow::{anyhow, Context, Result};
use plotters::prelude::*;

/// Font files tried, in order. plotters' pure-Rust ab_glyph text needs a font file; we load
/// Debian's DejaVu at run time rather than vendoring one.
const FONT_CANDIDATES: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
];

/// Registers a system sans-serif font once (plotters measures text with it for both
/// backends); returns false when no font file was found.
fn ensure_font() -> bool {
    use std::sync::OnceLock;
    static FONT_OK: OnceLock<bool> = OnceLock::new();
    *FONT_OK.get_or_init(|| {
        for path in FONT_CANDIDATES {
            if let Ok(bytes) = std::fs::read(path) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        false
    })
}

/// One named curve.
pub struct Series<'a> {
    /// Legend label.
    pub label: &'a str,
    /// Values, one per entry of the time axis.
    pub values: &'a [f64],
}

const COLOURS: [RGBColor; 4] = [BLUE, RED, RGBColor(0, 150, 0), RGBColor(200, 120, 0)];

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    y_label: &str,
    t: &[f64],
    series: &[Series<'_>],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| anyhow!("{e:?}"))?;
    let t_max = t.last().copied().unwrap_or(1.0).max(1e-9);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for s in series {
        for &v in s.values {
            if v.is_finite() {
                lo = lo.min(v);
                hi = hi.max(v);
            }
        }
    }
    if !lo.is_finite() || !hi.is_finite() {
        (lo, hi) = (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-9);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..t_max, (lo - pad)..(hi + pad))
        .map_err(|e| anyhow!("{e:?}"))?;
    chart
        .configure_mesh()
        .x_desc("time [s]")
        .y_desc(y_label)
        .draw()
        .map_err(|e| anyhow!("{e:?}"))?;
    for (i, s) in series.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        chart
            .draw_series(LineSeries::new(
                t.iter().copied().zip(s.values.iter().copied()),
                colour.stroke_width(1),
            ))
            .map_err(|e| anyhow!("{e:?}"))?
            .label(s.label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| anyhow!("{e:?}"))?;
    root.present().map_err(|e| anyhow!("{e:?}"))?;
    Ok(())
}

/// Writes `<stem>.svg` and `<stem>.png`; returns the files written.
pub fn plot_time_series(
    stem: &Path,
    title: &str,
    y_label: &str,
    t: &[f64],
    series: &[Series<'_>],
) -> Result<Vec<std::path::PathBuf>> {
    if !ensure_font() {
        return Err(anyhow!(
            "no DejaVuSans.ttf found in {FONT_CANDIDATES:?}; install Debian's fonts-dejavu-core to draw plots"
        ));
    }
    let mut written = Vec::new();
    let svg = stem.with_extension("svg");
    draw(
        SVGBackend::new(&svg, (1000, 500)).into_drawing_area(),
        title,
        y_label,
        t,
        series,
    )
    .with_context(|| format!("writing {}", svg.display()))?;
    written.push(svg);
    let png = stem.with_extension("png");
    draw(
        BitMapBackend::new(&png, (1000, 500)).into_drawing_area(),
        title,
        y_label,
        t,
        series,
    )
    .with_context(|| format!("writing {}", png.display()))?;
    written.push(png);
    Ok(written)
}

/// One panel of a multi-panel figure.
pub struct Panel<'a> {
    /// Panel title.
    pub title: &'a str,
    /// y-axis label.
    pub y_label: &'a str,
    /// Curves.
    pub series: Vec<Series<'a>>,
}

fn draw_panels<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    t: &[f64],
    panels: &[Panel<'_>],
    cols: usize,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| anyhow!("{e:?}"))?;
    let root = root
        .titled(title, ("sans-serif", 26))
        .map_err(|e| anyhow!("{e:?}"))?;
    let rows = panels.len().div_ceil(cols.max(1));
    let areas = root.split_evenly((rows, cols.max(1)));
    for (area, p) in areas.into_iter().zip(panels) {
        draw(area, p.title, p.y_label, t, &p.series)?;
    }
    Ok(())
}

/// Writes a grid of panels (`cols` wide) as `<stem>.svg` and `<stem>.png`.
pub fn plot_panels(
    stem: &Path,
    title: &str,
    t: &[f64],
    panels: &[Panel<'_>],
    cols: usize,
) -> Result<Vec<std::path::PathBuf>> {
    if !ensure_font() {
        return Err(anyhow!(
            "no DejaVuSans.ttf found in {FONT_CANDIDATES:?}; install Debian's fonts-dejavu-core to draw plots"
        ));
    }
    let rows = panels.len().div_ceil(cols.max(1)) as u32;
    let size = (700 * cols as u32, 380 * rows + 40);
    let svg = stem.with_extension("svg");
    draw_panels(
        SVGBackend::new(&svg, size).into_drawing_area(),
        title,
        t,
        panels,
        cols,
    )
    .with_context(|| format!("writing {}", svg.display()))?;
    let png = stem.with_extension("png");
    draw_panels(
        BitMapBackend::new(&png, size).into_drawing_area(),
        title,
        t,
        panels,
        cols,
    )
    .with_context(|| format!("writing {}", png.display()))?;
    Ok(vec![svg, png])
}
