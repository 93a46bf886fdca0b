//! `--max-loss-db`: the most compact glTF encoding of a set of splats whose renders stay within
//! a PSNR floor of the float export's.
//!
//! Candidates are every SH degree up to the splats' own, each as float accessors, quantized
//! accessors (rotations and opacities as normalized integers) and an SPZ payload
//! (`KHR_gaussian_splatting_compression_spz_2`) with the higher SH bands at the SPZ library's
//! 5 and 4 bits (`spz`) or at all 8 (`spz_full_sh`). Each is encoded in memory, read back through
//! gtex's own reader (so what is measured is what a client decodes) and rendered from
//! [`DIFF_VIEWS`](super::diff::DIFF_VIEWS) against the float export at full degree; the smallest
//! whose worst view holds wins. The float export at full degree measures 100 dB against itself,
//! so a choice always exists.

use crate::core::splats::{ShPolicy, Splats};
use crate::error::{Error, Result};
use crate::formats::gltf::{self, Compression};
use crate::formats::spz::ShBits;
use serde::Serialize;

/// One encoding measured.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EncodingTrial {
    /// "float", "quantized", "spz" or "spz_full_sh".
    pub encoding: &'static str,
    pub sh_degree: u8,
    /// The splats' GLB bytes (without a base mesh).
    pub bytes: usize,
    /// Worst view's PSNR (dB) against the float export.
    pub psnr_min: f64,
    /// Seconds to encode the GLB in memory, and to read it back through gtex's reader.
    pub encode_s: f64,
    pub decode_s: f64,
}

/// What [`choose_encoding`] chose, and everything it measured (smallest first).
#[derive(Clone, Debug, Serialize)]
pub struct EncodingChoice {
    pub max_loss_db: f64,
    pub chosen: EncodingTrial,
    pub float_bytes: usize,
    pub render_size: u32,
    pub tried: Vec<EncodingTrial>,
}

impl EncodingChoice {
    /// The choice in one line, for front ends.
    pub fn summary(&self) -> String {
        format!(
            "encoding within {} dB: {} at SH degree {}, {} against float's {} ({:.2}× smaller), worst view {:.1} dB ({} encodings measured)",
            self.max_loss_db,
            self.chosen.encoding,
            self.chosen.sh_degree,
            crate::error::human_bytes(self.chosen.bytes as u64),
            crate::error::human_bytes(self.float_bytes as u64),
            self.float_bytes as f64 / self.chosen.bytes.max(1) as f64,
            self.chosen.psnr_min,
            self.tried.len()
        )
    }

    /// The export options of the choice.
    pub fn options(&self) -> super::Encoding {
        encoding_of(self.chosen.encoding, self.chosen.sh_degree)
    }
}

/// The candidates, by name.
const CANDIDATES: [&str; 4] = ["float", "quantized", "spz", "spz_full_sh"];

fn encoding_of(name: &str, degree: u8) -> super::Encoding {
    let sh = ShPolicy::Exactly(degree);
    let e = super::Encoding { sh, ..Default::default() };
    match name {
        "quantized" => super::Encoding { quantize: true, ..e },
        "spz" => super::Encoding { compress: Compression::Spz, ..e },
        "spz_full_sh" => super::Encoding { compress: Compression::Spz, spz_sh_bits: ShBits::FULL, ..e },
        _ => e,
    }
}

fn encode(s: &Splats, e: &super::Encoding) -> Result<Vec<u8>> {
    let opt =
        gltf::ExportOptions { sh: e.sh, quantize: e.quantize, compress: e.compress, spz_sh_bits: e.spz_sh_bits, ..Default::default() };
    let mut out = Vec::new();
    gltf::write_glb(s, None, &opt, &mut out).map_err(|e| Error::Usage(format!("encoding the splats: {e}")))?;
    Ok(out)
}

fn decode(bytes: &[u8]) -> Result<Splats> {
    let doc = gltf::Document::from_glb(bytes).map_err(|e| Error::Usage(format!("reading an encoding back: {e}")))?;
    gltf::splats::read(&doc).map_err(|e| Error::Usage(format!("reading an encoding back: {e}")))
}

/// Every candidate encoding of `s` (see the module docs), each encoded, read back and rendered
/// at `size`² against the float export at full degree; smallest first. Also returns the float
/// export's bytes.
pub fn measure_encodings(s: &Splats, size: u32) -> Result<(Vec<EncodingTrial>, usize)> {
    let full = s.sh.degree;
    let t0 = std::time::Instant::now();
    let float = encode(s, &encoding_of("float", full))?;
    let float_s = t0.elapsed().as_secs_f64();
    let t1 = std::time::Instant::now();
    let reference = decode(&float)?;
    let float_read_s = t1.elapsed().as_secs_f64();
    let opt = super::diff::DiffOptions { unordered: false, render_size: size };
    let mut tried = Vec::new();
    for degree in 0..=full {
        for name in CANDIDATES {
            if name == "spz_full_sh" && degree == 0 {
                continue; // no higher bands: the same bytes as "spz"
            }
            let e = encoding_of(name, degree);
            let t0 = std::time::Instant::now();
            let (bytes, encode_s) = if degree == full && name == "float" {
                (float.clone(), float_s)
            } else {
                match encode(s, &e) {
                    Ok(b) => (b, t0.elapsed().as_secs_f64()),
                    // SPZ cannot hold positions beyond its 24-bit fixed point: not a candidate here.
                    Err(_) if e.compress == Compression::Spz => continue,
                    Err(e) => return Err(e),
                }
            };
            let t1 = std::time::Instant::now();
            let back = decode(&bytes)?;
            let decode_s = if degree == full && name == "float" { float_read_s } else { t1.elapsed().as_secs_f64() };
            let d = super::diff::diff(&reference, &back, &opt);
            tried.push(EncodingTrial {
                encoding: name,
                sh_degree: degree,
                bytes: bytes.len(),
                psnr_min: d.psnr_min.unwrap_or(100.0),
                encode_s,
                decode_s,
            });
        }
    }
    tried.sort_by(|a, b| a.bytes.cmp(&b.bytes).then(b.psnr_min.total_cmp(&a.psnr_min)));
    Ok((tried, float.len()))
}

/// Chooses the most compact encoding of `s` within `max_loss_db` of the float export (see the
/// module docs); renders are `size`² pixels.
pub fn choose_encoding(s: &Splats, max_loss_db: f64, size: u32) -> Result<EncodingChoice> {
    if !(max_loss_db > 0.0 && max_loss_db.is_finite()) {
        return Err(Error::BadOption { name: "max_loss_db", value: max_loss_db.to_string(), msg: "give a positive number of dB".into() });
    }
    let (tried, float_bytes) = measure_encodings(s, size)?;
    // The float export at full degree measures 100 dB against itself, so this always finds one.
    let chosen = tried.iter().find(|t| t.psnr_min >= max_loss_db).cloned().unwrap_or(EncodingTrial {
        encoding: "float",
        sh_degree: s.sh.degree,
        bytes: float_bytes,
        psnr_min: 100.0,
        encode_s: 0.0,
        decode_s: 0.0,
    });
    Ok(EncodingChoice { max_loss_db, chosen, float_bytes, render_size: size, tried })
}
