//! The learning-curve figure: exploration return (left) and deterministic-policy return
//! (middle or right) against episodes, one colour per method, as in the paper's Figs. 3–6; and,
//! when any run succeeded, a third panel of the success rate over the last Table I window, the
//! curve whose peak Table I reports (the paper's Fig. 6 shows the same for Baxter).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;

use super::{aggregate, rolling_rate, Column, Experiment, ReportError, SavGol, SuccessOptions, Summary};

/// The font used when `AGENT_FONT` is unset (Debian's `fonts-dejavu-core`).
const DEJAVU: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

/// Smallest figure that still fits two panels with their labels.
const MIN_SIZE: (u32, u32) = (400, 240);

/// One colour per method, cycled: matplotlib's tab10 reordered so the first two are the
/// paper's blue (Ornstein–Uhlenbeck) and red (trajectory optimisation).
const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// How the figure looks.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlotOptions {
    /// Width in pixels (1600).
    pub width: u32,
    /// Height in pixels (600).
    pub height: u32,
    /// Whether to draw the Savitzky–Golay smoothed mean (window 21, order 1) in bold over a light
    /// raw mean, as the paper does (on).
    pub smooth: bool,
    /// A title above the panels (none).
    pub title: Option<String>,
    /// The success panel's window and column (Table I's; `report_dir` passes its own).
    pub success: SuccessOptions,
}

impl Default for PlotOptions {
    fn default() -> Self {
        PlotOptions { width: 1600, height: 600, smooth: true, title: None, success: SuccessOptions::default() }
    }
}

/// Draws `experiment` into a PNG at `path` (the format follows the extension).
///
/// Each method gets its std band (light), its 95 % confidence band (stronger) and its mean; with
/// [`PlotOptions::smooth`] the mean is drawn thin and light and the smoothed mean bold on top.
pub fn plot(experiment: &Experiment, path: &Path, opts: &PlotOptions) -> Result<(), ReportError> {
    check_size(opts)?;
    ensure_font()?;
    let err = |e: String| ReportError::Plot { path: path.to_path_buf(), message: e };
    let root = BitMapBackend::new(path, (opts.width, opts.height)).into_drawing_area();
    draw(&root, experiment, opts).map_err(|e| err(e.to_string()))?;
    root.present().map_err(|e| err(e.to_string()))
}

/// Draws the same figure as [`plot`] into memory: `width · height` RGB pixels, row by row.
pub fn render_rgb(experiment: &Experiment, opts: &PlotOptions) -> Result<Vec<u8>, ReportError> {
    check_size(opts)?;
    ensure_font()?;
    let err = |e: String| ReportError::Plot { path: PathBuf::from("<memory>"), message: e };
    let mut buf = vec![255u8; opts.width as usize * opts.height as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (opts.width, opts.height)).into_drawing_area();
        draw(&root, experiment, opts).map_err(|e| err(e.to_string()))?;
        root.present().map_err(|e| err(e.to_string()))?;
    }
    Ok(buf)
}

fn check_size(opts: &PlotOptions) -> Result<(), ReportError> {
    let (min_width, min_height) = MIN_SIZE;
    if opts.width < min_width || opts.height < min_height {
        return Err(ReportError::PlotSize { width: opts.width, height: opts.height, min_width, min_height });
    }
    Ok(())
}

/// Registers the label font once per process; plotters' ab_glyph backend wants `'static`
/// bytes, so the file is read once and leaked.
fn ensure_font() -> Result<(), ReportError> {
    static FONT: OnceLock<Result<(), String>> = OnceLock::new();
    FONT.get_or_init(register_font_file).clone().map_err(|reason| ReportError::Font { reason })
}

fn register_font_file() -> Result<(), String> {
    let path = font_path()?;
    let bytes = std::fs::read(&path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
    plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
        .map_err(|_| format!("{} is not a TrueType/OpenType font", path.display()))
}

/// `$AGENT_FONT` when it names a file, else DejaVu Sans.
fn font_path() -> Result<PathBuf, String> {
    let candidates: Vec<PathBuf> =
        std::env::var_os("AGENT_FONT").map(PathBuf::from).into_iter().chain([PathBuf::from(DEJAVU)]).collect();
    candidates.iter().find(|p| p.is_file()).cloned().ok_or_else(|| {
        let tried: Vec<String> = candidates.iter().map(|p| p.display().to_string()).collect();
        format!("none of {} exists", tried.join(", "))
    })
}

type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    experiment: &Experiment,
    opts: &PlotOptions,
) -> DrawResult<DB> {
    let scale = f64::from(opts.height) / 600.0;
    root.fill(&WHITE)?;
    let area = match &opts.title {
        Some(t) => root.titled(t, ("sans-serif", 30.0 * scale))?,
        None => root.clone(),
    };
    let succeeded =
        experiment.methods.iter().flat_map(|m| &m.runs).any(|r| r.successes(opts.success.column).contains(&true));
    let panels = area.split_evenly((1, if succeeded { 3 } else { 2 }));
    let returns = |column| curves(experiment, opts, |r| r.series(column));
    panel(&panels[0], experiment, returns(Column::ExploreReturn), ("Exploration", "Return"), opts, None, true)?;
    panel(&panels[1], experiment, returns(Column::EvalReturn), ("Deterministic policy", "Return"), opts, None, false)?;
    if succeeded {
        let (window, column) = (opts.success.window, opts.success.column);
        let rate = curves(experiment, opts, |r| {
            rolling_rate(&r.successes(column), window).iter().map(|v| 100.0 * v).collect()
        });
        let caption = format!("Success, last {window} {}", column.episodes());
        panel(&panels[2], experiment, rate, (&caption, "Success rate (%)"), opts, Some((0.0, 100.0)), false)?;
    }
    Ok(())
}

/// A method's curves, computed once for both the range and the drawing.
struct Curves {
    summary: Vec<Summary>,
    smoothed: Option<Vec<f64>>,
}

/// Every method's per-episode mean, spread and smoothed mean of a per-run series.
fn curves(experiment: &Experiment, opts: &PlotOptions, series: impl Fn(&super::Run) -> Vec<f64>) -> Vec<Curves> {
    experiment
        .methods
        .iter()
        .map(|m| {
            let summary = aggregate(&m.runs.iter().map(&series).collect::<Vec<_>>());
            let smoothed =
                opts.smooth.then(|| SavGol::PAPER.apply(&summary.iter().map(|s| s.mean).collect::<Vec<_>>()));
            Curves { summary, smoothed }
        })
        .collect()
}

/// One panel, captioned and with its y axis named by `labels`; `y` fixes the range (unset: it
/// covers the curves).
fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    experiment: &Experiment,
    curves: Vec<Curves>,
    (caption, y_desc): (&str, &str),
    opts: &PlotOptions,
    y: Option<(f64, f64)>,
    legend: bool,
) -> DrawResult<DB> {
    let scale = f64::from(opts.height) / 600.0;
    let episodes = experiment.methods.iter().map(|m| m.max_episodes()).max().unwrap_or(0);
    let x_max = episodes.saturating_sub(1).max(1) as f64;
    let (y_lo, y_hi) = y.unwrap_or_else(|| y_range(&curves));
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 26.0 * scale))
        .margin((12.0 * scale) as u32)
        .x_label_area_size((50.0 * scale) as u32)
        .y_label_area_size((70.0 * scale) as u32)
        .build_cartesian_2d(0.0..x_max, y_lo..y_hi)?;
    chart
        .configure_mesh()
        .x_desc("Episode")
        .y_desc(y_desc)
        .label_style(("sans-serif", 16.0 * scale))
        .axis_desc_style(("sans-serif", 20.0 * scale))
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_label_formatter(&|y| format!("{y}"))
        .bold_line_style(RGBColor(225, 225, 225))
        .light_line_style(TRANSPARENT)
        .draw()?;
    for (i, (method, c)) in experiment.methods.iter().zip(&curves).enumerate() {
        let color = PALETTE[i % PALETTE.len()];
        draw_method(&mut chart, c, color, scale)?;
        let width = (3.0 * scale).max(1.0) as u32;
        chart
            .draw_series(std::iter::empty::<PathElement<(f64, f64)>>())?
            .label(method.name.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(width)));
    }
    if legend && !experiment.methods.is_empty() {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .label_font(("sans-serif", 18.0 * scale))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(180, 180, 180))
            .draw()?;
    }
    Ok(())
}

type Chart<'a, DB> =
    ChartContext<'a, DB, Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>>;

fn draw_method<DB: DrawingBackend>(
    chart: &mut Chart<'_, DB>,
    c: &Curves,
    color: RGBColor,
    scale: f64,
) -> DrawResult<DB> {
    let px = |w: f64| (w * scale).max(1.0) as u32;
    let bands = band(&c.summary, |s| s.std)
        .into_iter()
        .map(|p| (p, 0.12))
        .chain(band(&c.summary, |s| s.ci95).into_iter().map(|p| (p, 0.22)));
    chart.draw_series(bands.map(|(p, alpha)| Polygon::new(p, color.mix(alpha).filled())))?;
    let mean = c.summary.iter().map(|s| s.mean);
    let mean_style =
        if c.smoothed.is_some() { color.mix(0.45).stroke_width(px(1.0)) } else { color.stroke_width(px(2.0)) };
    for seg in segments(mean) {
        chart.draw_series(std::iter::once(PathElement::new(seg, mean_style)))?;
    }
    if let Some(smoothed) = &c.smoothed {
        for seg in segments(smoothed.iter().copied()) {
            chart.draw_series(std::iter::once(PathElement::new(seg, color.stroke_width(px(3.0)))))?;
        }
    }
    Ok(())
}

/// Closed polygons of `mean ± half(s)` over each stretch of episodes where both are finite
/// (a single run has no spread, so its episodes get no band).
fn band(summary: &[Summary], half: impl Fn(&Summary) -> f64) -> Vec<Vec<(f64, f64)>> {
    let mut out = Vec::new();
    let mut run: Vec<(f64, f64, f64)> = Vec::new();
    for (k, s) in summary.iter().enumerate() {
        let h = half(s);
        if s.mean.is_finite() && h.is_finite() {
            run.push((k as f64, s.mean - h, s.mean + h));
        } else if !run.is_empty() {
            out.push(polygon(&std::mem::take(&mut run)));
        }
    }
    if !run.is_empty() {
        out.push(polygon(&run));
    }
    out
}

fn polygon(run: &[(f64, f64, f64)]) -> Vec<(f64, f64)> {
    run.iter().map(|&(x, _, hi)| (x, hi)).chain(run.iter().rev().map(|&(x, lo, _)| (x, lo))).collect()
}

/// A line's points split at non-finite values, so a gap stays a gap.
fn segments(y: impl Iterator<Item = f64>) -> Vec<Vec<(f64, f64)>> {
    let mut out = vec![Vec::new()];
    for (k, v) in y.enumerate() {
        if v.is_finite() {
            out.last_mut().expect("never empty").push((k as f64, v));
        } else if !out.last().expect("never empty").is_empty() {
            out.push(Vec::new());
        }
    }
    out.retain(|s| !s.is_empty());
    out
}

/// The y range covering every mean, std band and smoothed value, padded by 5 %.
///
/// The confidence band is left out: with two runs its t factor is 12.7, and one such episode
/// would flatten every curve; the chart clips it instead.
fn y_range(curves: &[Curves]) -> (f64, f64) {
    let values = curves.iter().flat_map(|c| {
        let bands = c.summary.iter().flat_map(|s| [s.mean, s.mean - s.std, s.mean + s.std]);
        bands.chain(c.smoothed.iter().flatten().copied())
    });
    let (lo, hi) =
        values.filter(|v| v.is_finite()).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = if hi > lo { 0.05 * (hi - lo) } else { 1.0 };
    (lo - pad, hi + pad)
}
