//! Small deterministic helpers shared by every layer: a seeded random number generator,
//! reductions whose result does not depend on the number of threads, Morton ordering, and
//! the memory check that refuses sizes the machine cannot hold.

pub mod check;

/// Declare an enum of plain variants together with `ALL`, every variant in declaration
/// order, so that the list is written once: `closed_set! { /// doc #[derive(..)] pub enum
/// Name { /// doc A, /// doc B } }`.
macro_rules! closed_set {
    (
        $(#[$meta:meta])*
        $vis:vis enum $name:ident {
            $($(#[$variant_meta:meta])* $variant:ident,)*
        }
    ) => {
        $(#[$meta])*
        $vis enum $name {
            $($(#[$variant_meta])* $variant,)*
        }

        impl $name {
            /// Every variant, in declaration order.
            pub const ALL: [$name; [$(stringify!($variant)),*].len()] = [$($name::$variant),*];
        }
    };
}
pub(crate) use closed_set;

use glam::DVec3;
use rayon::prelude::*;

/// Fixed chunk length of the deterministic reductions. The partition into chunks depends only
/// on the input length, never on the thread pool, so the sums are bit-identical for any number
/// of threads.
pub const REDUCTION_CHUNK: usize = 4096;

/// Peak memory of the whole program per sphere, bytes: packing plus engine arrays measured at
/// 0.68 KiB a sphere at 100 000 spheres (docs/performance.md), with a margin for contacts.
pub const BYTES_PER_SPHERE: u64 = 1024;

/// Memory available to this process, bytes (`MemAvailable` of /proc/meminfo where there is
/// one; else none, and only the address-space limit applies).
pub fn available_memory_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// Refuse to make `count` items of `bytes_each` bytes when they would not fit in the memory
/// available (or overflow the address space), with the estimate in the message, instead of
/// letting the allocation abort the program.
pub fn check_memory(what: &str, count: u64, bytes_each: u64) -> Result<(), String> {
    let gib = |b: f64| b / (1u64 << 30) as f64;
    let needed = count as f64 * bytes_each as f64;
    let limit = available_memory_bytes().map_or(isize::MAX as f64, |b| b as f64);
    if needed > limit {
        return Err(format!(
            "{count} {what} need about {:.1} GiB; this machine has {:.1} GiB available",
            gib(needed),
            gib(limit)
        ));
    }
    Ok(())
}

/// Largest text input (target, study, experiment file, measured specimen curve), bytes: a
/// thousand times the largest shipped one, and small enough that reading it cannot exhaust
/// memory.
pub const MAX_TEXT_FILE_BYTES: u64 = 16 << 20;

/// Read an input file of at most `limit` bytes. Refuses what is not a regular file (a FIFO
/// would block the read forever, a device such as `/dev/zero` never ends) before opening it,
/// and stops reading one byte past the limit, so neither a special file nor a huge one can
/// hang the program or exhaust its memory. The error is a sentence without the path.
pub fn read_input_file(path: &std::path::Path, limit: u64) -> Result<Vec<u8>, String> {
    use std::io::Read;
    let meta = std::fs::metadata(path).map_err(|e| e.to_string())?;
    if !meta.is_file() {
        let what = if meta.is_dir() {
            "a directory"
        } else {
            "not a regular file (a pipe, socket or device)"
        };
        return Err(format!("is {what}; give a regular file"));
    }
    let too_large = || {
        format!(
            "is larger than the {} an input file of this kind may be",
            format_bytes(limit)
        )
    };
    if meta.len() > limit {
        return Err(too_large());
    }
    let file = std::fs::File::open(path).map_err(|e| e.to_string())?;
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    file.take(limit + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| e.to_string())?;
    // The file may have grown since its size was read.
    if bytes.len() as u64 > limit {
        return Err(too_large());
    }
    Ok(bytes)
}

/// [`read_input_file`] for UTF-8 text of at most [`MAX_TEXT_FILE_BYTES`].
pub fn read_text_file(path: &std::path::Path) -> Result<String, String> {
    let bytes = read_input_file(path, MAX_TEXT_FILE_BYTES)?;
    String::from_utf8(bytes).map_err(|_| "is not UTF-8 text".to_string())
}

/// A byte count in the largest binary unit that keeps it at least 1 (`16 MiB`).
pub fn format_bytes(bytes: u64) -> String {
    const UNITS: [&str; 5] = ["bytes", "KiB", "MiB", "GiB", "TiB"];
    let mut value = bytes as f64;
    let mut unit = 0;
    while value >= 1024.0 && unit + 1 < UNITS.len() {
        value /= 1024.0;
        unit += 1;
    }
    if value.fract() == 0.0 {
        format!("{value} {}", UNITS[unit])
    } else {
        format!("{value:.1} {}", UNITS[unit])
    }
}

/// Longest number a message prints as written; longer ones (`-1e308` in full is 310
/// characters) are rewritten in exponent form.
pub const LONGEST_SHOWN_NUMBER: usize = 24;

/// A message fit for one line of stderr: line breaks become `; `, and every decimal number
/// longer than [`LONGEST_SHOWN_NUMBER`] characters is printed in exponent form (`-1e308`).
pub fn one_line_message(message: &str) -> String {
    let text = message.trim().replace(['\r', '\n'], "; ");
    let mut out = String::with_capacity(text.len());
    let mut rest = text.as_str();
    while let Some(start) = rest.find(|c: char| c.is_ascii_digit()) {
        // A sign and the digits, point and digits that follow.
        let start = if rest[..start].ends_with('-') {
            start - 1
        } else {
            start
        };
        let len = rest[start..]
            .char_indices()
            .skip(1)
            .find(|(_, c)| !(c.is_ascii_digit() || *c == '.'))
            .map_or(rest.len() - start, |(i, _)| i);
        let number = &rest[start..start + len];
        out.push_str(&rest[..start]);
        match number.parse::<f64>() {
            Ok(v) if number.len() > LONGEST_SHOWN_NUMBER => out.push_str(&format!("{v:e}")),
            _ => out.push_str(number),
        }
        rest = &rest[start + len..];
    }
    out.push_str(rest);
    out
}

/// Sum `f(i)` for `i in 0..n`, bit-identically for any thread count (fixed chunks, each summed
/// in order, chunk sums added in order).
pub fn det_sum<F>(n: usize, f: F) -> f64
where
    F: Fn(usize) -> f64 + Sync,
{
    let chunks = n.div_ceil(REDUCTION_CHUNK);
    let partial: Vec<f64> = (0..chunks)
        .into_par_iter()
        .map(|c| {
            let end = ((c + 1) * REDUCTION_CHUNK).min(n);
            (c * REDUCTION_CHUNK..end).map(&f).fold(0.0, |a, b| a + b)
        })
        .collect();
    partial.into_iter().fold(0.0, |a, b| a + b)
}

/// Vector version of [`det_sum`].
pub fn det_sum_vec<F>(n: usize, f: F) -> DVec3
where
    F: Fn(usize) -> DVec3 + Sync,
{
    let chunks = n.div_ceil(REDUCTION_CHUNK);
    let partial: Vec<DVec3> = (0..chunks)
        .into_par_iter()
        .map(|c| {
            let end = ((c + 1) * REDUCTION_CHUNK).min(n);
            (c * REDUCTION_CHUNK..end)
                .map(&f)
                .fold(DVec3::ZERO, |a, b| a + b)
        })
        .collect();
    partial.into_iter().fold(DVec3::ZERO, |a, b| a + b)
}

/// Largest `f(i)` (max is exact and order-independent, so any split is deterministic).
pub fn par_max<F>(n: usize, f: F) -> f64
where
    F: Fn(usize) -> f64 + Sync + Send,
{
    (0..n)
        .into_par_iter()
        .with_min_len(1024)
        .map(f)
        .reduce(|| f64::NEG_INFINITY, f64::max)
}

/// Axis-aligned bounding box of points, `(min, max)`.
pub fn bounding_box(points: &[DVec3]) -> (DVec3, DVec3) {
    points
        .par_iter()
        .with_min_len(1024)
        .fold(
            || (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
            |(lo, hi), p| (lo.min(*p), hi.max(*p)),
        )
        .reduce(
            || (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
            |(a, b), (c, d)| (a.min(c), b.max(d)),
        )
}

/// SplitMix64 followed by xoshiro256**: small, fast, reproducible on every platform.
#[derive(Clone, Debug)]
pub struct Rng {
    s: [u64; 4],
}

impl Rng {
    /// Generator seeded from one 64-bit seed.
    pub fn new(seed: u64) -> Self {
        let mut z = seed;
        let mut next = || {
            z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut x = z;
            x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            x ^ (x >> 31)
        };
        Self {
            s: [next(), next(), next(), next()],
        }
    }

    /// Next raw 64-bit value.
    pub fn next_u64(&mut self) -> u64 {
        let result = self.s[1].wrapping_mul(5).rotate_left(7).wrapping_mul(9);
        let t = self.s[1] << 17;
        self.s[2] ^= self.s[0];
        self.s[3] ^= self.s[1];
        self.s[1] ^= self.s[2];
        self.s[0] ^= self.s[3];
        self.s[2] ^= t;
        self.s[3] = self.s[3].rotate_left(45);
        result
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Standard normal deviate (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// Spread the lower 21 bits of `v` so that two zero bits separate each.
fn spread_bits(v: u64) -> u64 {
    let mut x = v & 0x1f_ffff;
    x = (x | (x << 32)) & 0x1f_0000_0000_ffff;
    x = (x | (x << 16)) & 0x1f_0000_ff00_00ff;
    x = (x | (x << 8)) & 0x100f_00f0_0f00_f00f;
    x = (x | (x << 4)) & 0x10c3_0c30_c30c_30c3;
    x = (x | (x << 2)) & 0x1249_2492_4924_9249;
    x
}

/// Morton (Z-order) code of a point on a grid of cell size `cell` anchored at `origin`.
pub fn morton_code(p: DVec3, origin: DVec3, cell: f64) -> u64 {
    let q = ((p - origin) / cell).max(DVec3::ZERO);
    let (x, y, z) = (q.x as u64, q.y as u64, q.z as u64);
    spread_bits(x) | (spread_bits(y) << 1) | (spread_bits(z) << 2)
}

/// Permutation that sorts `points` along the Z-order curve (ties by index, so it is stable).
pub fn morton_order(points: &[DVec3], cell: f64) -> Vec<usize> {
    let (lo, _) = bounding_box(points);
    let mut keyed: Vec<(u64, usize)> = points
        .iter()
        .enumerate()
        .map(|(i, p)| (morton_code(*p, lo, cell), i))
        .collect();
    keyed.sort_unstable();
    keyed.into_iter().map(|(_, i)| i).collect()
}

/// Peak resident memory of this process in bytes (Linux `VmHWM`), if known.
pub fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|kb| kb.parse::<u64>().ok())
        .map(|kb| kb * 1024)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn det_sum_is_independent_of_pool_size() {
        let f = |i: usize| ((i as f64) * 0.37).sin() * 1e-3 + 1e7 * ((i % 7) as f64);
        let n = 100_003;
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let two = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let a = one.install(|| det_sum(n, f));
        let b = two.install(|| det_sum(n, f));
        assert_eq!(a.to_bits(), b.to_bits());
    }

    #[test]
    fn input_files_refuse_special_files_and_stop_at_their_limit() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("pipe");
        let made = std::process::Command::new("mkfifo").arg(&fifo).status();
        if made.is_ok_and(|s| s.success()) {
            // Would block forever if it were opened.
            let e = read_input_file(&fifo, 100).unwrap_err();
            assert!(e.contains("not a regular file"), "{e}");
        }
        if std::path::Path::new("/dev/zero").exists() {
            let e = read_input_file(std::path::Path::new("/dev/zero"), 100).unwrap_err();
            assert!(e.contains("not a regular file"), "{e}");
        }
        let e = read_input_file(dir.path(), 100).unwrap_err();
        assert!(e.contains("directory"), "{e}");
        let big = dir.path().join("big.toml");
        std::fs::write(&big, vec![b'#'; 2048]).unwrap();
        let e = read_input_file(&big, 1024).unwrap_err();
        assert!(e.contains("larger than the 1 KiB"), "{e}");
        assert_eq!(read_input_file(&big, 2048).unwrap().len(), 2048);
        assert_eq!(format_bytes(MAX_TEXT_FILE_BYTES), "16 MiB");
    }

    #[test]
    fn messages_stay_on_one_line_and_print_huge_numbers_in_exponent_form() {
        let huge = format!("must be in [0, 1e6], got {}", -1e308);
        assert!(huge.len() > 300);
        assert_eq!(one_line_message(&huge), "must be in [0, 1e6], got -1e308");
        assert_eq!(
            one_line_message("a\nb: 0.5 of 2e11 at 7.000000000000001"),
            "a; b: 0.5 of 2e11 at 7.000000000000001"
        );
        assert_eq!(
            one_line_message(&format!("x {}", 123456789012345678901234567890.5_f64)),
            "x 1.2345678901234568e29"
        );
        assert_eq!(one_line_message("host:1234 trial 7"), "host:1234 trial 7");
    }

    #[test]
    fn morton_orders_neighbouring_cells_together() {
        assert_eq!(spread_bits(0b11), 0b1001);
        let o = DVec3::ZERO;
        assert!(
            morton_code(DVec3::new(0.5, 0.5, 0.5), o, 1.0)
                < morton_code(DVec3::new(1.5, 0.0, 0.0), o, 1.0)
        );
    }
}
