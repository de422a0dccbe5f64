//! ArUco dictionaries: the inner `n x n` bit pattern of every marker id, as the camera sees it
//! (1 = white cell, row-major from the marker's top-left cell, most significant bit first).
//! The predefined tables in `hal/data/aruco/` are OpenCV's, read off the images OpenCV draws
//! (`tools/aruco/make_dictionaries.py`), so boards printed with OpenCV decode to the same ids.

use super::ArucoError;

/// One ArUco dictionary.
#[derive(Clone, Debug, PartialEq)]
pub struct Dictionary {
    pub name: String,
    /// Inner cells per side (3..=7: OpenCV's dictionaries go up to 7x7).
    pub bits: usize,
    /// Bit errors a read code may have and still match (OpenCV's `maxCorrectionBits`).
    pub max_correction: u32,
    /// `codes[id]`: the pattern at rotation 0.
    pub codes: Vec<u64>,
}

/// A read code matched to a dictionary id.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CodeMatch {
    pub id: u32,
    /// Quarter turns clockwise the read pattern is of the dictionary's: the marker's own top-left
    /// corner is the read quad's corner `rotation`.
    pub rotation: u8,
    /// Bits that differed.
    pub distance: u32,
}

const PREDEFINED: [(&str, &str); 3] = [
    (
        "DICT_4X4_50",
        include_str!("../../data/aruco/DICT_4X4_50.txt"),
    ),
    (
        "DICT_5X5_100",
        include_str!("../../data/aruco/DICT_5X5_100.txt"),
    ),
    (
        "DICT_6X6_250",
        include_str!("../../data/aruco/DICT_6X6_250.txt"),
    ),
];

impl Dictionary {
    /// Names of the predefined dictionaries.
    pub fn predefined_names() -> impl Iterator<Item = &'static str> {
        PREDEFINED.iter().map(|p| p.0)
    }

    /// A predefined dictionary by its OpenCV name (`DICT_4X4_50`, `DICT_5X5_100`, `DICT_6X6_250`).
    pub fn predefined(name: &str) -> Result<Dictionary, ArucoError> {
        let text = PREDEFINED
            .iter()
            .find(|p| p.0 == name)
            .ok_or_else(|| ArucoError::UnknownDictionary(name.to_string()))?
            .1;
        Dictionary::parse(text)
    }

    /// Parses the text format of `hal/data/aruco/*.txt` (`#` comments, `name`, `bits`,
    /// `max_correction`, then one hex code per id).
    pub fn parse(text: &str) -> Result<Dictionary, ArucoError> {
        let bad = |line: usize, why: &str| ArucoError::BadDictionary {
            line,
            why: why.to_string(),
        };
        let (mut name, mut bits, mut max_correction) = (None, None, None);
        let mut codes = Vec::new();
        for (k, raw) in text.lines().enumerate() {
            let line = raw.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let mut it = line.split_whitespace();
            let first = it.next().unwrap_or_default();
            match (first, it.next()) {
                ("name", Some(v)) => name = Some(v.to_string()),
                ("bits", Some(v)) => {
                    let b: usize = v.parse().map_err(|_| bad(k + 1, "bits is not a number"))?;
                    if !(3..=7).contains(&b) {
                        return Err(bad(k + 1, "bits must be 3..=7"));
                    }
                    bits = Some(b);
                }
                ("max_correction", Some(v)) => {
                    max_correction = Some(
                        v.parse()
                            .map_err(|_| bad(k + 1, "max_correction is not a number"))?,
                    )
                }
                (hex, None) => {
                    let b = bits.ok_or_else(|| bad(k + 1, "code before `bits`"))?;
                    let c = u64::from_str_radix(hex, 16)
                        .map_err(|_| bad(k + 1, "code is not hexadecimal"))?;
                    if c >> (b * b) != 0 {
                        return Err(bad(k + 1, "code has more than bits^2 bits"));
                    }
                    codes.push(c);
                }
                _ => return Err(bad(k + 1, "unknown line")),
            }
        }
        let bits = bits.ok_or_else(|| bad(0, "no `bits` line"))?;
        if codes.is_empty() {
            return Err(bad(0, "no codes"));
        }
        Ok(Dictionary {
            name: name.unwrap_or_default(),
            bits,
            max_correction: max_correction.unwrap_or(0),
            codes,
        })
    }

    /// The pattern of `code` turned a quarter clockwise.
    pub fn rotate_cw(&self, code: u64) -> u64 {
        let n = self.bits;
        let bit = |c: u64, r: usize, col: usize| (c >> (n * n - 1 - (r * n + col))) & 1;
        let mut out = 0;
        for r in 0..n {
            for col in 0..n {
                // new (r, col) shows old (n-1-col, r)
                out = (out << 1) | bit(code, n - 1 - col, r);
            }
        }
        out
    }

    /// The id whose pattern, at one of the four rotations, is closest to `read` within
    /// `max_correction` bits (the lowest id and rotation on a tie).
    pub fn identify(&self, read: u64) -> Option<CodeMatch> {
        let mut best: Option<CodeMatch> = None;
        let mut r = read;
        for rotation in 0..4u8 {
            for (id, &c) in self.codes.iter().enumerate() {
                let distance = (c ^ r).count_ones();
                if distance <= self.max_correction && best.is_none_or(|b| distance < b.distance) {
                    best = Some(CodeMatch {
                        id: id as u32,
                        rotation,
                        distance,
                    });
                }
            }
            // turning the read pattern back a quarter: three clockwise turns
            r = self.rotate_cw(self.rotate_cw(self.rotate_cw(r)));
        }
        best
    }

    /// Cell `(row, col)` of marker `id` (with its black border: rows/cols 0 and n+1 are black):
    /// true = white.
    pub fn cell_white(&self, id: u32, row: usize, col: usize) -> bool {
        let n = self.bits;
        if row == 0 || col == 0 || row > n || col > n {
            return false;
        }
        let (r, c) = (row - 1, col - 1);
        (self.codes[id as usize] >> (n * n - 1 - (r * n + c))) & 1 == 1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn predefined_dictionaries_load_with_their_sizes() {
        for (name, n, count) in [
            ("DICT_4X4_50", 4, 50),
            ("DICT_5X5_100", 5, 100),
            ("DICT_6X6_250", 6, 250),
        ] {
            let d = Dictionary::predefined(name).unwrap();
            assert_eq!((d.bits, d.codes.len()), (n, count), "{name}");
            // every code is itself at distance 0, at rotation 0
            for (id, &c) in d.codes.iter().enumerate() {
                let m = d.identify(c).unwrap();
                assert_eq!(
                    (m.id, m.rotation, m.distance),
                    (id as u32, 0, 0),
                    "{name} {id}"
                );
            }
        }
        assert!(matches!(
            Dictionary::predefined("DICT_7X7_1000"),
            Err(ArucoError::UnknownDictionary(_))
        ));
    }

    #[test]
    fn rotated_and_corrupted_codes_are_identified() {
        let d = Dictionary::predefined("DICT_4X4_50").unwrap();
        assert_eq!(d.max_correction, 1);
        for id in [0u32, 7, 49] {
            let c = d.codes[id as usize];
            let mut r = c;
            for q in 0..4u8 {
                let m = d.identify(r).unwrap();
                assert_eq!((m.id, m.rotation), (id, q), "id {id} turn {q}");
                // one flipped bit still matches, with distance 1
                assert_eq!(d.identify(r ^ 1).map(|m| (m.id, m.distance)), Some((id, 1)));
                r = d.rotate_cw(r);
            }
            assert_eq!(r, c, "four quarter turns are the identity");
        }
    }

    #[test]
    fn malformed_dictionary_text_names_the_line() {
        let e = Dictionary::parse("bits 4\nzz\n").unwrap_err();
        assert_eq!(
            e,
            ArucoError::BadDictionary {
                line: 2,
                why: "code is not hexadecimal".into()
            }
        );
        assert!(Dictionary::parse("bits 4\n1ffff\n").is_err());
        assert!(Dictionary::parse("f\n").is_err());
        assert!(Dictionary::parse("bits 4\n").is_err());
        assert!(Dictionary::parse("bits 8\nff\n").is_err());
        assert!(Dictionary::parse("bits 99999999999999999999\nff\n").is_err());
    }
}
