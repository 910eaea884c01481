//! Per-frame curves as a PNG image (rendered to memory here; `io` writes the file). Text uses the
//! DejaVu Sans font compiled into the binary, so no system fonts are needed.

use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};

static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// An RGB image of `width` × `height` pixels.
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

/// Plots each named series against `x`, one panel per series stacked vertically.
pub fn curves(
    title: &str,
    x_label: &str,
    x: &[f64],
    series: &[(String, Vec<f64>)],
) -> Result<Image, String> {
    let _ = register_font("sans-serif", FontStyle::Normal, FONT);
    let (w, panel) = (900u32, 220u32);
    let h = 60 + panel * series.len().max(1) as u32;
    let mut rgb = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let (top, rest) = root.split_vertically(50);
        top.titled(title, ("sans-serif", 24))
            .map_err(|e| e.to_string())?;
        let panels = rest.split_evenly((series.len().max(1), 1));
        let (x0, x1) = (
            x.iter().cloned().fold(f64::INFINITY, f64::min),
            x.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
        );
        let x1 = if x1 > x0 { x1 } else { x0 + 1.0 };
        for ((name, y), area) in series.iter().zip(panels.iter()) {
            let finite: Vec<f64> = y.iter().cloned().filter(|v| v.is_finite()).collect();
            let (mut y0, mut y1) = (
                finite.iter().cloned().fold(f64::INFINITY, f64::min),
                finite.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
            );
            if !(y1 > y0) {
                y0 = if y0.is_finite() { y0 - 1.0 } else { 0.0 };
                y1 = y0 + 2.0;
            }
            let pad = 0.05 * (y1 - y0);
            let mut chart = ChartBuilder::on(area)
                .margin(10)
                .x_label_area_size(35)
                .y_label_area_size(80)
                .caption(name, ("sans-serif", 18))
                .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))
                .map_err(|e| e.to_string())?;
            let step = (y1 - y0 + 2.0 * pad) / 10.0;
            let y_fmt = |v: &f64| tick_label(*v, step);
            chart
                .configure_mesh()
                .x_desc(x_label)
                .y_label_formatter(&y_fmt)
                .label_style(("sans-serif", 13))
                .draw()
                .map_err(|e| e.to_string())?;
            chart
                .draw_series(LineSeries::new(
                    x.iter()
                        .cloned()
                        .zip(y.iter().cloned())
                        .filter(|(_, v)| v.is_finite()),
                    &BLUE,
                ))
                .map_err(|e| e.to_string())?;
        }
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(Image {
        width: w,
        height: h,
        rgb,
    })
}

/// A y tick label with as many digits as ticks `step` apart need to differ: fixed-point for
/// magnitudes from 0.01 to 10⁵, scientific otherwise (plotters' default rounds the ticks of a
/// narrow range such as 0.00115–0.00118 to the same few labels).
fn tick_label(v: f64, step: f64) -> String {
    let step = step.abs().max(f64::MIN_POSITIVE);
    let a = v.abs();
    if a == 0.0 {
        return "0".to_string();
    }
    if (1e-2..1e5).contains(&a) {
        let decimals = (-step.log10()).ceil().max(0.0) as usize;
        format!("{v:.decimals$}")
    } else {
        let digits = (a / step).log10().ceil().max(1.0) as usize;
        format!("{v:.digits$e}")
    }
}

/// One curve of an overlay plot: its name, points, and whether it is drawn as markers (measured
/// reference data) rather than a line.
pub struct Curve {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    pub markers: bool,
}

/// Plots curves on one pair of axes with a legend (e.g. a simulated dam-break front against
/// Martin & Moyce's measurements).
pub fn overlay(
    title: &str,
    x_label: &str,
    y_label: &str,
    curves: &[Curve],
) -> Result<Image, String> {
    let _ = register_font("sans-serif", FontStyle::Normal, FONT);
    let (w, h) = (900u32, 560u32);
    let mut rgb = vec![255u8; (w * h * 3) as usize];
    let pts = || {
        curves
            .iter()
            .flat_map(|c| c.points.iter())
            .filter(|p| p.0.is_finite() && p.1.is_finite())
    };
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for &(x, y) in pts() {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    if !(x1 > x0) || !(y1 > y0) {
        return Err("nothing to plot: the curves have no spread".into());
    }
    let pad = 0.05 * (y1 - y0);
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let mut chart = ChartBuilder::on(&root)
            .margin(15)
            .caption(title, ("sans-serif", 22))
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(|e| e.to_string())?;
        let colours = [BLUE, RED, GREEN, MAGENTA, CYAN, BLACK];
        for (k, c) in curves.iter().enumerate() {
            let colour = colours[k % colours.len()];
            let finite = c
                .points
                .iter()
                .cloned()
                .filter(|p| p.0.is_finite() && p.1.is_finite());
            if c.markers {
                chart
                    .draw_series(finite.map(|p| Circle::new(p, 4, colour.filled())))
                    .map_err(|e| e.to_string())?
                    .label(c.name.clone())
                    .legend(move |(x, y)| Circle::new((x + 10, y), 4, colour.filled()));
            } else {
                chart
                    .draw_series(LineSeries::new(finite, colour.stroke_width(2)))
                    .map_err(|e| e.to_string())?
                    .label(c.name.clone())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
                    });
            }
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 15))
            .draw()
            .map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(Image {
        width: w,
        height: h,
        rgb,
    })
}

#[cfg(test)]
mod tests {
    use super::tick_label;

    /// Ticks of narrow and wide ranges get distinct labels that read back close to the values.
    #[test]
    fn tick_labels_differ_where_the_ticks_do() {
        for (lo, hi) in [
            (0.00115, 0.00118),
            (0.017, 0.0186),
            (2.7, 3.1),
            (1e-6, 5e-6),
            (0.0, 1e4),
        ] {
            let step = (hi - lo) / 10.0;
            let labels: Vec<String> = (0..=10)
                .map(|k| tick_label(lo + k as f64 * step, step))
                .collect();
            for (k, l) in labels.iter().enumerate() {
                let v: f64 = l.parse().unwrap();
                assert!(
                    (v - (lo + k as f64 * step)).abs() <= 0.5 * step,
                    "{l} for tick {k} of {lo}..{hi}"
                );
            }
            let mut uniq = labels.clone();
            uniq.dedup();
            assert_eq!(uniq.len(), labels.len(), "{labels:?}");
        }
    }
}
