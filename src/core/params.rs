//! Parameters that travel inside files (the synthesis parameters a bake's GLB carries), so
//! that the formats layer can write and read them without depending on the stage that uses them.

/// Synthesis methods, from plain tiling to the paper's method.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Plain tiling: the exemplar repeated.
    Repeat,
    /// Triangle-grid blending with uniform random patch offsets.
    Random,
    /// `random` + variance-preserving blending.
    Variance,
    /// Triangle-grid blending with autocovariance-preserving patch selection.
    Autocov,
    /// `autocov` + variance-preserving blending: the paper's method.
    Full,
}

impl Method {
    pub fn all() -> [Method; 5] {
        [Method::Repeat, Method::Random, Method::Variance, Method::Autocov, Method::Full]
    }
    pub fn variance_preserving(self) -> bool {
        matches!(self, Method::Variance | Method::Full)
    }
    pub fn autocov(self) -> bool {
        matches!(self, Method::Autocov | Method::Full)
    }
}

/// Synthesis parameters.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SynthParams {
    pub method: Method,
    pub seed: u32,
    /// Triangle edge in texels; 0 = a third of the exemplar's side.
    pub patch_size: f32,
    /// Weight sharpening exponent γ.
    pub sharpness: f32,
    /// Probability that a vertex ignores the autocovariance and draws a uniform offset.
    pub randomness: f32,
    /// o_m of eq. 1; a negative value disables opacity-aware weights.
    pub opacity_threshold: f32,
}

impl Default for SynthParams {
    fn default() -> Self {
        SynthParams { method: Method::Full, seed: 1, patch_size: 0.0, sharpness: 4.0, randomness: 0.2, opacity_threshold: 0.1 }
    }
}

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Method, String> {
        Method::all()
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| format!("'{s}' is not a synthesis method (repeat, random, variance, autocov, full)"))
    }
}

impl Method {
    /// The lowercase name used on the command line and in files.
    pub fn name(self) -> &'static str {
        match self {
            Method::Repeat => "repeat",
            Method::Random => "random",
            Method::Variance => "variance",
            Method::Autocov => "autocov",
            Method::Full => "full",
        }
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}
