//! The library's errors: one typed error per stage, all converted into the one [`Error`].
//!
//! Every failure that a user can cause (a bad file, a wrong argument) is an [`Error`] whose
//! `Display` is one line that names the file (where there is one) and the cause; the binary
//! prints `gtex: error: <Display>` and exits 1. Sources are not repeated in the line: an
//! [`Error::Io`] shows the OS message once. Panics are bugs.
//!
//! Stage errors (`TexturizeError`, `SynthError`, `MeshError`, `BakeError`, `RenderError`, and
//! `GpuError` with the `gpu` feature) say what went wrong in the stage's own terms; the caller
//! that knows which file fed the stage attaches it with `Error::texturize(path, e)` and friends,
//! so that an error blames the right file (or none, when an argument was wrong).

use std::path::{Path, PathBuf};

/// What can go wrong in gtex.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The operating system refused a read or write.
    #[error("{}: {}", path.display(), io_message(source))]
    Io { path: PathBuf, source: std::io::Error },
    /// The file is not in the format it claims (bad header, truncated body, impossible values).
    #[error("{}: {msg}", path.display())]
    Format { path: PathBuf, msg: String },
    /// The file's format is recognised but this variant of it is not supported.
    #[error("{}: unsupported: {msg}", path.display())]
    Unsupported { path: PathBuf, msg: String },
    /// Data that parsed but breaks an invariant (e.g. a zero quaternion).
    #[error("{}: invalid data: {msg}", path.display())]
    Invalid { path: PathBuf, msg: String },
    /// A bad argument or an impossible request, not tied to a file.
    #[error("{0}")]
    Usage(String),
    /// An option of a request (`pipeline::BakeRequest`) out of its range, by the request's own
    /// (snake_case) name; front ends may spell the name their way (the CLI as `--kebab-case`).
    #[error("{name} {value}: {msg}")]
    BadOption { name: &'static str, value: String, msg: String },
    /// A request whose estimated memory exceeds the budget.
    #[error("{}{source}", prefix(path))]
    Budget { path: Option<PathBuf>, source: BudgetError },
    #[error("{}{source}", prefix(path))]
    Texturize { path: Option<PathBuf>, source: TexturizeError },
    #[error("{}{source}", prefix(path))]
    Synth { path: Option<PathBuf>, source: SynthError },
    #[error("{}{source}", prefix(path))]
    Mesh { path: Option<PathBuf>, source: MeshError },
    #[error("{}{source}", prefix(path))]
    Bake { path: Option<PathBuf>, source: BakeError },
    #[error("{}{source}", prefix(path))]
    Render { path: Option<PathBuf>, source: RenderError },
    #[error("{}{source}", prefix(path))]
    Light { path: Option<PathBuf>, source: LightError },
    #[error(transparent)]
    Gpu(#[from] GpuError),
}

fn prefix(path: &Option<PathBuf>) -> String {
    path.as_ref().map(|p| format!("{}: ", p.display())).unwrap_or_default()
}

/// The OS message without Rust's " (os error N)" suffix.
fn io_message(e: &std::io::Error) -> String {
    let s = e.to_string();
    match s.rfind(" (os error ") {
        Some(k) if s.ends_with(')') => s[..k].to_string(),
        _ => s,
    }
}

/// `1.2 GB`-style sizes for messages.
pub fn human_bytes(b: u64) -> String {
    let b = b as f64;
    if b >= 1e9 {
        format!("{:.1} GB", b / 1e9)
    } else if b >= 1e6 {
        format!("{:.0} MB", b / 1e6)
    } else {
        format!("{:.0} kB", (b / 1e3).max(1.0))
    }
}

/// Result alias for the library.
pub type Result<T, E = Error> = std::result::Result<T, E>;

macro_rules! stage_ctors {
    ($($fn_:ident => $var:ident($ty:ty)),* $(,)?) => {
        impl Error {
            $(
                #[doc = concat!("A [`", stringify!($ty), "`] caused by the input `path`.")]
                pub fn $fn_(path: impl AsRef<Path>, source: $ty) -> Self {
                    Error::$var { path: Some(path.as_ref().to_path_buf()), source }
                }
            )*
        }
        $(
            impl From<$ty> for Error {
                fn from(source: $ty) -> Self {
                    Error::$var { path: None, source }
                }
            }
        )*
    };
}

stage_ctors!(
    texturize => Texturize(TexturizeError),
    synth => Synth(SynthError),
    mesh => Mesh(MeshError),
    bake => Bake(BakeError),
    render => Render(RenderError),
    budget => Budget(BudgetError),
    light => Light(LightError),
);

/// Why a light is refused.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum LightError {
    #[error("light has {0} SH coefficients (expected 1, 4 or 9 RGB triples)")]
    Count(usize),
    #[error("light coefficient {0} is not finite")]
    NonFinite(usize),
    #[error("light has a negative intensity (DC of channel {0} is {1})")]
    Negative(usize, f32),
    #[error("light '{0}': {1}")]
    Spec(String, String),
}

impl Error {
    pub fn io(path: impl AsRef<Path>, source: std::io::Error) -> Self {
        Error::Io { path: path.as_ref().to_path_buf(), source }
    }
    pub fn format(path: impl AsRef<Path>, msg: impl std::fmt::Display) -> Self {
        Error::Format { path: path.as_ref().to_path_buf(), msg: msg.to_string() }
    }
    pub fn unsupported(path: impl AsRef<Path>, msg: impl std::fmt::Display) -> Self {
        Error::Unsupported { path: path.as_ref().to_path_buf(), msg: msg.to_string() }
    }
    pub fn invalid(path: impl AsRef<Path>, msg: impl std::fmt::Display) -> Self {
        Error::Invalid { path: path.as_ref().to_path_buf(), msg: msg.to_string() }
    }
}

/// Texturizing a capture failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TexturizeError {
    #[error("the capture has no splats")]
    Empty,
    #[error("texture size {layers}×{res}×{res} is out of range (res 1..=4096, layers 1..=64)")]
    Size { layers: usize, res: usize },
    #[error("the mesh has no UVs to texturize into")]
    NoUvs,
    #[error("the mesh has no triangle with both world and UV area")]
    NoSurface,
    #[error("the mesh does not fit the capture: {:.1} % of its Gaussians are farther than {limit:.4} from the surface (at most half may be)", 100.0 * fraction)]
    Misfit { fraction: f64, limit: f64 },
    #[error("cannot decompose: {0}")]
    Appearance(String),
}

/// Synthesis (or a measure of it) was asked for something it cannot do.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SynthError {
    #[error("the exemplar is {width}×{height}: synthesis needs square texels and a square exemplar")]
    NotSquare { width: usize, height: usize },
    #[error("output size {0} is not in 1..=32768 texels")]
    Size(usize),
    #[error("sharpness must be positive and randomness in [0, 1]")]
    Params,
    #[error("exemplar and output differ: {0}")]
    Mismatch(String),
}

/// Preparing a mesh (its UVs, an xatlas atlas) failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MeshError {
    #[error("the mesh has no triangles")]
    NoTriangles,
    #[error("the mesh has no UVs")]
    NoUvs,
    /// The mesh's own UVs cannot serve (the message says why).
    #[error("{0}")]
    Uvs(String),
    #[error("the mesh is too large for xatlas")]
    TooLarge,
    #[error("{0}")]
    Xatlas(String),
}

/// Baking a texture onto a mesh failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BakeError {
    #[error("the mesh has no UVs (unwrap it first)")]
    NoUvs,
    #[error("the mesh has no surface or no UV area")]
    NoSurface,
    #[error("the mesh's UV scale is undefined")]
    UvScale,
    #[error("texel size {0} is not a positive number")]
    TexelSize(f64),
    #[error("texel size {texel_size} gives {resolution:.0} texels per UV unit (must be 1..=65536)")]
    Resolution { texel_size: f64, resolution: f64 },
    /// A UV triangle so large (UVs far outside the atlas) that rasterizing it alone is unbounded work.
    #[error("UV triangle {triangle} spans {texels:.3e} texels at {resolution} texels per UV unit (at most {limit:.3e}): UVs far outside the atlas?")]
    UvBox { triangle: usize, texels: f64, resolution: usize, limit: f64 },
    /// The bake's estimated output exceeds the memory budget.
    #[error(transparent)]
    Budget(#[from] BudgetError),
    #[error(transparent)]
    Synth(#[from] SynthError),
    #[error(transparent)]
    Bind(#[from] BindError),
    #[error("level of detail {0} is above the highest, 8")]
    Lod(u32),
}

/// A bake's binding ([`crate::bake::bind`]) could not be made, read or applied.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BindError {
    /// The splats carry no binding (they were not baked with `--bind`).
    #[error("no binding column {0} (bake with --bind)")]
    MissingColumn(String),
    #[error("binding column {column}, splat {index}: {value} is out of range")]
    BadValue { column: &'static str, index: usize, value: f32 },
    /// The mesh to remap onto is not the bound mesh's topology.
    #[error("not the bound mesh's topology: {0}")]
    Topology(String),
    #[error("a binding holds at most 2^24 triangles (this mesh has {0})")]
    TooManyTriangles(usize),
}

/// A render or image comparison could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RenderError {
    /// The camera is unusable (the message says why).
    #[error("camera: {0}")]
    Camera(String),
    /// A `--camera`-style specification did not parse.
    #[error("{0}")]
    CameraSpec(String),
    #[error("{0}")]
    Compare(String),
}

/// Why the GPU renderer (`render::gpu`, feature `gpu`) or its viewer could not run. Defined here,
/// with plain messages, so that the one error type does not depend on the renderer.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    #[error(
        "no GPU adapter found ({0}); install a Vulkan driver (Debian/Ubuntu: `apt install mesa-vulkan-drivers` \
         gives Mesa's lavapipe, which runs on the CPU)"
    )]
    NoAdapter(String),
    #[error("could not open the GPU device '{adapter}': {msg}")]
    Device { adapter: String, msg: String },
    #[error("GPU error: {0}")]
    Wgpu(String),
    #[error("scene too large for this GPU: {0}")]
    TooLarge(String),
    #[error("bad camera: {0}")]
    Camera(String),
    /// The viewer could not open or drive its window.
    #[error("{0}")]
    Window(String),
}

/// A request whose estimated allocation exceeds the memory budget (`core::budget::MemoryBudget`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{what}: about {} needed (estimated), over the memory budget of {}", human_bytes(*estimate), human_bytes(*limit))]
pub struct BudgetError {
    pub what: String,
    pub estimate: u64,
    pub limit: u64,
}

/// A format error without a path yet: parsers work on byte slices and the I/O layer attaches
/// the file name (see [`WithPath`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct ParseError(pub String);

/// Data that breaks a type's invariant (`Splats::check`, `GaussianTexture::validate`,
/// `Mesh::check_finite`); the message names the first offending element.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct InvariantError(pub String);

/// A writer could not encode the data in its format (e.g. a position outside SPZ's fixed point).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct EncodeError(pub String);

impl From<String> for ParseError {
    fn from(s: String) -> Self {
        ParseError(s)
    }
}

impl From<&str> for ParseError {
    fn from(s: &str) -> Self {
        ParseError(s.to_string())
    }
}

/// Shorthand for building a [`ParseError`] result.
pub fn bad<T>(msg: impl Into<String>) -> Result<T, ParseError> {
    Err(ParseError(msg.into()))
}

/// Attaches a file path to a path-less parse result.
pub trait WithPath<T> {
    fn at(self, path: &Path) -> Result<T>;
}

impl<T> WithPath<T> for Result<T, ParseError> {
    fn at(self, path: &Path) -> Result<T> {
        self.map_err(|e| Error::format(path, e.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn io_errors_print_the_os_message_once() {
        let e = Error::io("lawn.ply", std::io::Error::from_raw_os_error(2));
        assert_eq!(e.to_string(), "lawn.ply: No such file or directory");
    }

    #[test]
    fn stage_errors_name_their_file_only_when_given_one() {
        assert_eq!(Error::from(BakeError::TexelSize(-0.01)).to_string(), "texel size -0.01 is not a positive number");
        assert_eq!(Error::bake("spot.obj", BakeError::NoUvs).to_string(), "spot.obj: the mesh has no UVs (unwrap it first)");
    }
}
