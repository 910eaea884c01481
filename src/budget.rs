//! The memory budget: sizes that come from input or flags are checked against it before the
//! memory is allocated, so that a typo (`--res 100000`) or an outlier is an error naming the
//! cause and the estimated size, not an allocation abort. The budget is the machine's available
//! memory unless `--max-memory` says otherwise (`cli::setup` sets it).

use std::sync::atomic::{AtomicU64, Ordering};

static BUDGET: AtomicU64 = AtomicU64::new(u64::MAX);
static FROM_FLAG: AtomicU64 = AtomicU64::new(0);

/// Sets the budget in bytes; `from_flag`: it was given by `--max-memory`.
pub fn set(bytes: u64, from_flag: bool) {
    BUDGET.store(bytes, Ordering::Relaxed);
    FROM_FLAG.store(from_flag as u64, Ordering::Relaxed);
}

/// The budget in bytes (u64::MAX: none).
pub fn get() -> u64 {
    BUDGET.load(Ordering::Relaxed)
}

/// Ok when `bytes` fit the budget; else the message "WHAT needs about N; the memory budget is
/// M (…)".
pub fn check(bytes: f64, what: impl FnOnce() -> String) -> Result<(), String> {
    check_against(bytes, get(), FROM_FLAG.load(Ordering::Relaxed) == 1, what)
}

/// [`check`] for a lower bound on the memory (the largest buffers only): "WHAT needs at least
/// N; …".
pub fn check_at_least(bytes: f64, what: impl FnOnce() -> String) -> Result<(), String> {
    check_against(bytes, get(), FROM_FLAG.load(Ordering::Relaxed) == 1, what)
        .map_err(|e| e.replacen(" needs about ", " needs at least ", 1))
}

fn check_against(
    bytes: f64,
    b: u64,
    from_flag: bool,
    what: impl FnOnce() -> String,
) -> Result<(), String> {
    if bytes.is_finite() && bytes <= b as f64 {
        return Ok(());
    }
    let source = if from_flag {
        "--max-memory"
    } else {
        "the available memory; --max-memory changes it"
    };
    Err(format!(
        "{} needs about {}; the memory budget is {} ({source})",
        what(),
        human(bytes),
        human(b as f64)
    ))
}

/// "8G", "512M", "1.5T", "64k" or a plain number of bytes.
pub fn parse_size(s: &str) -> Result<u64, String> {
    let t = s.trim();
    let (num, unit) = match t.find(|c: char| c.is_ascii_alphabetic()) {
        Some(i) => (&t[..i], t[i..].to_ascii_lowercase()),
        None => (t, String::new()),
    };
    let scale = match unit.trim_end_matches(['b', 'i']) {
        "" => 1.0,
        "k" => 1024.0,
        "m" => 1024f64.powi(2),
        "g" => 1024f64.powi(3),
        "t" => 1024f64.powi(4),
        _ => return Err(format!("'{s}' is not a size (e.g. 8G, 512M)")),
    };
    match num.trim().parse::<f64>() {
        Ok(v) if v > 0.0 && (v * scale).is_finite() && v * scale < u64::MAX as f64 => {
            Ok((v * scale) as u64)
        }
        _ => Err(format!("'{s}' is not a size (e.g. 8G, 512M)")),
    }
}

/// Bytes in binary units, 3 significant digits.
pub fn human(bytes: f64) -> String {
    if !bytes.is_finite() {
        return "more than can be counted".into();
    }
    let units = ["B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"];
    let mut v = bytes;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < units.len() {
        v /= 1024.0;
        u += 1;
    }
    if v >= 1024.0 {
        return format!("{:.3e} B", bytes);
    }
    format!("{v:.3} {}", units[u])
        .replace(".000 ", " ")
        .trim()
        .to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_and_print_in_binary_units() {
        assert_eq!(parse_size("8G"), Ok(8 << 30));
        assert_eq!(parse_size("512MiB"), Ok(512 << 20));
        assert_eq!(parse_size("1.5k"), Ok(1536));
        assert_eq!(parse_size("100"), Ok(100));
        for bad in ["", "x", "-1G", "3Q", "0"] {
            assert!(parse_size(bad).is_err(), "{bad}");
        }
        assert_eq!(human(1536.0), "1.500 KiB");
        assert_eq!(human(8.0 * 1024f64.powi(3)), "8 GiB");
    }

    #[test]
    fn check_compares_against_the_budget() {
        assert!(check_against(1000.0, 1 << 20, true, || "x".into()).is_ok());
        let e = check_against(4e6, 1 << 20, true, || "a grid".into()).unwrap_err();
        assert!(
            e.contains("a grid needs about 3.815 MiB; the memory budget is 1 MiB (--max-memory)"),
            "{e}"
        );
        let e = check_against(f64::INFINITY, 1 << 30, false, || "y".into()).unwrap_err();
        assert!(e.contains("available memory"), "{e}");
    }
}
