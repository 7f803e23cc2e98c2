//! Cornell point-cloud text (`pcdXXXX.txt`).
//!
//! The files carry a PCD v0.7 ASCII header and one point per line,
//! `x y z rgb index`, in millimetres in the camera frame. As GG-CNN's
//! `DepthImage.from_pcd`, every line of five fields whose first field is a
//! number is a point; its `index` places it on the 640x480 sensor grid at
//! `row = index / 640`, `col = index % 640`, and its depth is the distance
//! `sqrt(x² + y² + z²) / 1000` metres. Pixels no point reaches are holes (NaN;
//! GG-CNN writes 0 there, which means the same to its hole filling).

use super::{DepthImage, FrameError};

/// Columns of the Cornell sensor grid.
pub const CORNELL_WIDTH: usize = 640;
/// Rows of the Cornell sensor grid.
pub const CORNELL_HEIGHT: usize = 480;

/// The point fields of a Cornell file, in order.
const FIELDS: [&str; 5] = ["x", "y", "z", "rgb", "index"];

/// Decodes Cornell point-cloud text into a 640x480 depth frame.
pub(super) fn decode(bytes: &[u8]) -> Result<DepthImage, FrameError> {
    let mut metres = vec![f32::NAN; CORNELL_WIDTH * CORNELL_HEIGHT];
    let mut declared_points: Option<u64> = None;
    let mut points = 0u64;
    for (n, raw) in bytes.split(|&b| b == b'\n').enumerate() {
        let line_no = n + 1;
        let line = std::str::from_utf8(raw).map_err(|_| FrameError::Malformed {
            detail: format!("line {line_no} is not text"),
        })?;
        let fields: Vec<&str> = line.split_ascii_whitespace().collect();
        let Some(&first) = fields.first() else {
            continue;
        };
        if let Some(value) = header_value(first, &fields) {
            match first {
                "DATA" if value != ["ascii"] => {
                    return Err(FrameError::UnsupportedFormat {
                        detail: format!(
                            "PCD data '{}': only ASCII point clouds are read",
                            value.join(" ")
                        ),
                    })
                }
                "FIELDS" if value != FIELDS => {
                    return Err(FrameError::UnsupportedFormat {
                        detail: format!(
                            "PCD fields '{}': Cornell point clouds have 'x y z rgb index'",
                            value.join(" ")
                        ),
                    })
                }
                "POINTS" => {
                    let count = value.first().and_then(|v| v.parse().ok());
                    declared_points = Some(count.ok_or_else(|| FrameError::Malformed {
                        detail: format!("line {line_no}: bad POINTS count"),
                    })?);
                }
                _ => {}
            }
            continue;
        }
        // GG-CNN's rule: five fields, the first a number, or not a point line.
        if fields.len() != 5 || first.parse::<f64>().is_err() {
            continue;
        }
        let (index, depth) = parse_point(&fields).ok_or_else(|| FrameError::Malformed {
            detail: format!("line {line_no}: bad point '{}'", line.trim()),
        })?;
        let slot = usize::try_from(index)
            .ok()
            .and_then(|i| metres.get_mut(i))
            .ok_or_else(|| FrameError::Malformed {
                detail: format!(
                    "line {line_no}: point index {index} is outside the \
                     {CORNELL_WIDTH}x{CORNELL_HEIGHT} frame"
                ),
            })?;
        *slot = depth;
        points += 1;
    }
    if let Some(declared) = declared_points {
        if points < declared {
            return Err(FrameError::Truncated {
                detail: format!("the header declares {declared} points but {points} were read"),
            });
        }
    }
    DepthImage::finish(CORNELL_WIDTH, CORNELL_HEIGHT, metres)
}

/// The values of a PCD header line (`VERSION`, `FIELDS`, ... `DATA`), or
/// `None` for any other line.
fn header_value<'a>(keyword: &str, fields: &'a [&'a str]) -> Option<&'a [&'a str]> {
    const KEYWORDS: [&str; 10] = [
        "VERSION",
        "FIELDS",
        "SIZE",
        "TYPE",
        "COUNT",
        "WIDTH",
        "HEIGHT",
        "VIEWPOINT",
        "POINTS",
        "DATA",
    ];
    KEYWORDS.contains(&keyword).then(|| &fields[1..])
}

/// Parses `x y z rgb index` into the pixel index and the depth in metres.
fn parse_point(fields: &[&str]) -> Option<(u64, f32)> {
    let coord = |i: usize| fields[i].parse::<f64>().ok();
    let (x, y, z) = (coord(0)?, coord(1)?, coord(2)?);
    // `rgb` is packed colour, unused; `index` may be printed as a float.
    let index = match fields[4].parse::<u64>() {
        Ok(i) => i,
        Err(_) => {
            let f = fields[4].parse::<f64>().ok()?;
            if !(f >= 0.0 && f.fract() == 0.0 && f < u64::MAX as f64) {
                return None;
            }
            f as u64
        }
    };
    Some((index, ((x * x + y * y + z * z).sqrt() / 1000.0) as f32))
}

#[cfg(test)]
mod tests {
    use super::super::test_util::scratch_path;
    use super::super::{load_depth, DepthImage, FrameError};
    use super::*;
    use std::fmt::Write;

    /// Writes points the way the Cornell files do.
    fn encode(points: &[(f64, f64, f64, usize)], declared: usize) -> String {
        let mut s = String::from(
            "# .PCD v.7 - Point Cloud Data file format\nFIELDS x y z rgb index\n\
             SIZE 4 4 4 4 4\nTYPE F F F F U\nCOUNT 1 1 1 1 1\n",
        );
        writeln!(
            s,
            "WIDTH {declared}\nHEIGHT 1\nPOINTS {declared}\nDATA ascii"
        )
        .unwrap();
        for &(x, y, z, i) in points {
            writeln!(s, "{x} {y} {z} 4.2108e+06 {i}").unwrap();
        }
        s
    }

    fn sample_points() -> Vec<(f64, f64, f64, usize)> {
        (0..5000)
            .map(|k| {
                let i = k * 61 % (CORNELL_WIDTH * CORNELL_HEIGHT);
                (600.0 + k as f64 * 0.01, -20.5 + (k % 7) as f64, 3.25, i)
            })
            .collect()
    }

    #[test]
    fn round_trips_points_onto_the_sensor_grid() {
        let pts = sample_points();
        let path = scratch_path("pcd0100.txt");
        std::fs::write(&path, encode(&pts, pts.len())).unwrap();
        let img = load_depth(&path).unwrap();
        std::fs::remove_file(path).ok();
        assert_eq!((img.width, img.height), (640, 480));
        assert_eq!(img.valid_pixels(), pts.len());
        for &(x, y, z, i) in &pts {
            let want = ((x * x + y * y + z * z).sqrt() / 1000.0) as f32;
            assert_eq!(img.get(i / 640, i % 640), Some(want));
        }
        assert!(img.get(0, 1).unwrap().is_nan());
    }

    #[test]
    fn crlf_lines_and_float_indices_are_read() {
        let text = "DATA ascii\r\n100.0 0 0 0 641\r\n200 0 0 0 6.42e2\r\n";
        let img = DepthImage::from_pcd_bytes(text.as_bytes()).unwrap();
        assert_eq!(img.get(1, 1), Some(0.1));
        assert_eq!(img.get(1, 2), Some(0.2));
    }

    #[test]
    fn bad_point_files_are_refused() {
        let pts = sample_points();
        let err = DepthImage::from_pcd_bytes(encode(&pts, pts.len() + 10).as_bytes()).unwrap_err();
        assert!(matches!(err, FrameError::Truncated { .. }), "{err}");

        let out_of_frame = encode(&[(1.0, 2.0, 3.0, 640 * 480)], 1);
        let err = DepthImage::from_pcd_bytes(out_of_frame.as_bytes()).unwrap_err();
        assert!(matches!(err, FrameError::Malformed { .. }), "{err}");
        assert!(err.to_string().contains("outside"), "{err}");

        let bad = DepthImage::from_pcd_bytes(b"1.0 2.0 zz 0 5\n").unwrap_err();
        assert!(matches!(bad, FrameError::Malformed { .. }), "{bad}");

        let binary = DepthImage::from_pcd_bytes(b"FIELDS x y z rgb index\nDATA binary\n");
        assert!(matches!(binary, Err(FrameError::UnsupportedFormat { .. })));

        let xyz = DepthImage::from_pcd_bytes(b"FIELDS x y z\nDATA ascii\n");
        assert!(matches!(xyz, Err(FrameError::UnsupportedFormat { .. })));

        let zeros = encode(&[(0.0, 0.0, 0.0, 10)], 1);
        assert!(matches!(
            DepthImage::from_pcd_bytes(zeros.as_bytes()),
            Err(FrameError::AllInvalid)
        ));
        assert!(matches!(
            DepthImage::from_pcd_bytes(b"# nothing here\n"),
            Err(FrameError::AllInvalid)
        ));
    }
}
