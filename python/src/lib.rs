//! `homnet._homnet`: the Python package's compiled half. Every call goes to the same Rust
//! function the `homnet` command calls (the estimator, the pair generator, the engines, the
//! quantiser, the weights reader and writer), so a result from Python is the command's result.
//! The GIL is released while anything is computed or read; errors arrive as `homnet.HomnetError`
//! carrying homnet's message (wrong array shapes and types as `ValueError` / `TypeError`).
//!
//! The Python-facing API (argument defaults, dicts and arrays) is `homnet/__init__.py`; this
//! module keeps to plain types.

use homnet_core::format::safetensors::{Dtype, SafeTensors};
use homnet_core::Tensor;
use homnet_train::data::{self, PairGenerator, Preset};
use homnet_train::estimator::{array_image, Estimator as StageEstimator};
use numpy::{
    IntoPyArray, PyArray2, PyArray3, PyArray4, PyArrayDyn, PyReadonlyArray2, PyReadonlyArray4, PyReadonlyArrayDyn,
};
use numpy::{PyArrayMethods, PyUntypedArrayMethods};
use pyo3::create_exception;
use pyo3::exceptions::{PyException, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

create_exception!(_homnet, HomnetError, PyException, "An error homnet reported (its message names the problem).");

fn err(e: homnet_train::Error) -> PyErr {
    HomnetError::new_err(e.to_string())
}

fn core_err(e: homnet_core::Error) -> PyErr {
    HomnetError::new_err(e.to_string())
}

/// Runs `f` without the GIL on this process's rayon pool. rayon's global pool does not survive
/// `fork()` (a PyTorch `DataLoader` worker is a forked copy of the parent without the pool's
/// threads, where the first parallel call would wait forever), so each process builds its own
/// pool on first use (`RAYON_NUM_THREADS` threads, else one per core).
fn detached<T: Send>(py: Python<'_>, f: impl FnOnce() -> PyResult<T> + Send) -> PyResult<T> {
    py.detach(|| pool()?.install(f))
}

fn pool() -> PyResult<Arc<rayon::ThreadPool>> {
    static POOL: Mutex<Option<(u32, Arc<rayon::ThreadPool>)>> = Mutex::new(None);
    let pid = std::process::id();
    let mut held = POOL.lock().unwrap_or_else(|e| e.into_inner());
    if let Some((owner, pool)) = held.as_ref() {
        if *owner == pid {
            return Ok(pool.clone());
        }
    }
    let pool = Arc::new(
        rayon::ThreadPoolBuilder::new()
            .build()
            .map_err(|e| HomnetError::new_err(format!("could not start homnet's threads: {e}")))?,
    );
    // A pool inherited through fork() has no threads here to stop: it is left alone.
    if let Some(inherited) = held.replace((pid, pool.clone())) {
        std::mem::forget(inherited);
    }
    Ok(pool)
}

/// A u8 image array of shape (H, W) as homnet's grey image (values / 255), named in errors.
fn gray(which: &str, a: &PyReadonlyArray2<'_, u8>) -> PyResult<data::GrayImage> {
    array_image(a.as_array()).map_err(|e| PyValueError::new_err(format!("image {which}: {e}")))
}

enum Route {
    /// The bundled default estimator (what `homnet estimate A B` runs without `--model`).
    Default(Box<homnet_train::align::Aligner>),
    /// A stage list (`homnet estimate --model S1 --stage S2 ...`).
    Stages(Box<StageEstimator>),
}

/// The estimator: the bundled default one, or a list of stage files.
#[pyclass(module = "homnet._homnet", name = "Estimator")]
struct Estimator {
    route: Mutex<Route>,
    name: String,
}

#[pymethods]
impl Estimator {
    /// `stages`: None for the bundled default estimator (read from `home`, a homnet checkout
    /// or the package's copy of its models), else the stage files in order.
    #[new]
    #[pyo3(signature = (stages, symmetries, home))]
    fn new(py: Python<'_>, stages: Option<Vec<PathBuf>>, symmetries: usize, home: PathBuf) -> PyResult<Self> {
        detached(py, || match stages {
            None => {
                if symmetries != 1 {
                    return Err(PyValueError::new_err(
                        "symmetries apply to a list of stages; the default estimator chooses its own route (give stages=[...])",
                    ));
                }
                let al = homnet_train::align::Aligner::bundled_at(&home).map_err(err)?;
                Ok(Estimator { route: Mutex::new(Route::Default(Box::new(al))), name: "homnet (default)".into() })
            }
            Some(paths) if paths.is_empty() => Err(PyValueError::new_err(
                "stages is an empty list: give None for the default estimator, or stage files",
            )),
            Some(paths) => {
                let est = StageEstimator::load(&paths).map_err(err)?.with_symmetries(symmetries).map_err(err)?;
                let name = est.name();
                Ok(Estimator { route: Mutex::new(Route::Stages(Box::new(est))), name })
            }
        })
    }

    /// The stages' names, or "homnet (default)".
    #[getter]
    fn name(&self) -> String {
        self.name.clone()
    }

    /// The estimate of the pair as `homnet estimate --json` prints it (a JSON text).
    #[pyo3(signature = (a, b, allow_different_sizes))]
    fn estimate_json(
        &self,
        py: Python<'_>,
        a: PyReadonlyArray2<'_, u8>,
        b: PyReadonlyArray2<'_, u8>,
        allow_different_sizes: bool,
    ) -> PyResult<String> {
        let (ia, ib) = (gray("A", &a)?, gray("B", &b)?);
        detached(py, || self.run(&ia, &ib, allow_different_sizes))
    }

    /// [`Estimator::estimate_json`] on two image files, loaded as the command loads them.
    #[pyo3(signature = (a, b, allow_different_sizes))]
    fn estimate_files_json(
        &self,
        py: Python<'_>,
        a: PathBuf,
        b: PathBuf,
        allow_different_sizes: bool,
    ) -> PyResult<String> {
        detached(py, || {
            let ia = data::load_image(&a).map_err(err)?;
            let ib = data::load_image(&b).map_err(err)?;
            self.run(&ia, &ib, allow_different_sizes)
        })
    }
}

impl Estimator {
    fn run(&self, a: &data::GrayImage, b: &data::GrayImage, allow_different_sizes: bool) -> PyResult<String> {
        let mut route =
            self.route.lock().map_err(|_| HomnetError::new_err("the estimator failed in another thread"))?;
        let v = match &mut *route {
            Route::Default(al) => {
                let e = al.estimate(a, b).map_err(err)?;
                homnet_train::cli::estimate::alignment_json(&e, a).map_err(err)?
            }
            Route::Stages(est) => {
                if (a.width, a.height) != (b.width, b.height) && !allow_different_sizes {
                    return Err(PyValueError::new_err(format!(
                        "A is {}x{} but B is {}x{}: give two images of the same size, or allow_different_sizes=True",
                        a.width, a.height, b.width, b.height
                    )));
                }
                homnet_train::cli::estimate::estimate_json(&est.estimate(a, b).map_err(err)?)
            }
        };
        Ok(v.to_string())
    }
}

/// An image file as the command loads it: grey (BT.601 luma for colour), as u8 of shape (H, W).
#[pyfunction]
fn load_gray<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyArray2<u8>>> {
    let (w, h, px) = detached(py, || {
        let im = data::load_image(&path).map_err(err)?;
        let px: Vec<u8> = im.data.iter().map(|&v| homnet_train::image_io::to_u8(v)).collect();
        Ok::<_, PyErr>((im.width, im.height, px))
    })?;
    px.into_pyarray(py).reshape([h, w])
}

/// A safetensors file read by homnet's reader (checksum, offsets and sizes checked): its
/// tensors by name and its metadata.
#[pyfunction]
fn read_safetensors<'py>(py: Python<'py>, path: PathBuf) -> PyResult<(Bound<'py, PyDict>, HashMap<String, String>)> {
    let bytes = detached(py, || {
        homnet_train::limits::read_limited(&path, homnet_train::limits::MAX_WEIGHTS_BYTES).map_err(err)
    })?;
    let file = SafeTensors::parse(&bytes)
        .map_err(|e| HomnetError::new_err(format!("{}: not a valid safetensors file: {e}", path.display())))?;
    let out = PyDict::new(py);
    for t in &file.tensors {
        let shape = t.shape.clone();
        let b = t.bytes;
        let array: Bound<'py, PyAny> = match t.dtype {
            Dtype::F32 => words(b, f32::from_le_bytes).into_pyarray(py).reshape(shape)?.into_any(),
            Dtype::I32 => words(b, i32::from_le_bytes).into_pyarray(py).reshape(shape)?.into_any(),
            Dtype::I8 => b.iter().map(|&v| v as i8).collect::<Vec<i8>>().into_pyarray(py).reshape(shape)?.into_any(),
            Dtype::U8 => b.to_vec().into_pyarray(py).reshape(shape)?.into_any(),
        };
        out.set_item(&t.name, array)?;
    }
    Ok((out, file.metadata.iter().cloned().collect()))
}

fn words<T>(bytes: &[u8], f: fn([u8; 4]) -> T) -> Vec<T> {
    bytes.chunks_exact(4).map(|c| f([c[0], c[1], c[2], c[3]])).collect()
}

/// Patches u8 [N, 2, P, P] and offsets f32 [N, 4, 2].
type Pairs<'py> = (Bound<'py, PyArray4<u8>>, Bound<'py, PyArray3<f32>>);

/// The paper's pair generator over a fixed list of images (files or directories, scanned as
/// `homnet generate` scans them), resized to the preset's size once.
#[pyclass(module = "homnet._homnet", name = "Generator")]
struct Generator {
    gen: PairGenerator,
    skipped: Vec<(String, String)>,
}

#[pymethods]
impl Generator {
    #[new]
    #[pyo3(signature = (images, preset, seed, augment, real_photo))]
    fn new(
        py: Python<'_>,
        images: Vec<PathBuf>,
        preset: &str,
        seed: u64,
        augment: HashMap<String, f64>,
        real_photo: bool,
    ) -> PyResult<Self> {
        let preset = Preset::by_name(preset).map_err(err)?;
        let augment = augment_of(&augment, real_photo)?;
        detached(py, || {
            if images.is_empty() {
                return Err(PyValueError::new_err("no images given"));
            }
            let (imgs, report) = data::load_dir(&images, preset.width, preset.height).map_err(err)?;
            let skipped = report.skipped.iter().map(|(f, why)| (f.display().to_string(), why.to_string())).collect();
            let gen = PairGenerator::new(std::sync::Arc::new(imgs), preset, seed, augment).map_err(err)?;
            Ok(Generator { gen, skipped })
        })
    }

    /// Pairs `start .. start + count`: patches u8 [count, 2, P, P] (A, then B) and offsets
    /// f32 [count, 4, 2] (the label d at the square's corners c: A's pixel c + d is B's pixel c).
    fn batch<'py>(&self, py: Python<'py>, start: u64, count: usize) -> PyResult<Pairs<'py>> {
        if count == 0 || count > homnet_train::limits::MAX_PAIRS {
            return Err(PyValueError::new_err(format!(
                "the number of pairs must be in 1..={}, got {count}",
                homnet_train::limits::MAX_PAIRS
            )));
        }
        if start.checked_add(count as u64).is_none() {
            return Err(PyValueError::new_err(format!("pairs {start} + {count} run past the last index")));
        }
        let p = self.gen.preset().patch;
        let (bytes, offsets) = detached(py, || {
            let pairs = self.gen.batch(start, count).map_err(err)?;
            let mut bytes = vec![0u8; count * 2 * p * p];
            let mut offsets = Vec::with_capacity(count * 8);
            for (pair, dst) in pairs.iter().zip(bytes.chunks_exact_mut(2 * p * p)) {
                data::dataset::pair_bytes(pair, dst);
                offsets.extend_from_slice(&pair.offsets);
            }
            Ok::<_, PyErr>((bytes, offsets))
        })?;
        Ok((bytes.into_pyarray(py).reshape([count, 2, p, p])?, offsets.into_pyarray(py).reshape([count, 4, 2])?))
    }

    /// Patch side in pixels.
    #[getter]
    fn patch(&self) -> usize {
        self.gen.preset().patch
    }

    /// The perturbation bound rho in pixels.
    #[getter]
    fn rho(&self) -> f32 {
        self.gen.preset().rho
    }

    /// The preset's name.
    #[getter]
    fn preset(&self) -> &'static str {
        self.gen.preset().name
    }

    /// The preset's default number of pairs (0: none).
    #[getter]
    fn default_pairs(&self) -> usize {
        self.gen.preset().pairs
    }

    /// Image files that could not be read, with the reason.
    #[getter]
    fn skipped(&self) -> Vec<(String, String)> {
        self.skipped.clone()
    }
}

/// The augmentations a dict of `homnet generate`'s flag names asks for (on top of
/// `--real-photo`'s strengths when `real_photo`; a non-zero value overrides, as on the command
/// line).
fn augment_of(given: &HashMap<String, f64>, real_photo: bool) -> PyResult<data::augment::Augment> {
    let get = |k: &str| given.get(k).copied().unwrap_or(0.0);
    let known = ["motion_blur", "noise", "brightness", "contrast", "occlusions", "gamma", "shading", "defocus", "jpeg"];
    if let Some(k) = given.keys().find(|k| !known.contains(&k.as_str())) {
        return Err(PyValueError::new_err(format!("unknown augmentation '{k}' (known: {})", known.join(", "))));
    }
    let count = |k: &str| -> PyResult<u32> {
        let v = get(k);
        if v < 0.0 || v.fract() != 0.0 || v > u32::MAX as f64 {
            return Err(PyValueError::new_err(format!("augmentation '{k}' takes a whole number >= 0, got {v}")));
        }
        Ok(v as u32)
    };
    let args = homnet_train::cli::AugmentArgs {
        motion_blur: count("motion_blur")?,
        noise: get("noise") as f32,
        brightness: get("brightness") as f32,
        contrast: get("contrast") as f32,
        occlusions: count("occlusions")?,
        gamma: get("gamma") as f32,
        shading: get("shading") as f32,
        defocus: get("defocus") as f32,
        jpeg: count("jpeg")?,
        real_photo,
    };
    let a = args.build();
    a.check().map_err(|e| PyValueError::new_err(format!("augmentations: {e}")))?;
    Ok(a)
}

/// A model file (f32 weights, a checkpoint, or int8) on the engine of its precision.
#[pyclass(module = "homnet._homnet", name = "Model")]
struct Model {
    model: homnet_train::predict::Model,
}

#[pymethods]
impl Model {
    #[new]
    fn new(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        detached(py, || Ok(Model { model: homnet_train::predict::load_model(&path).map_err(err)? }))
    }

    /// The head's raw outputs for a batch of normalised inputs f32 [N, 2, S, S]: [N, outputs].
    fn forward<'py>(&self, py: Python<'py>, x: PyReadonlyArray4<'_, f32>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let (t, n) = self.input(&x)?;
        let out = detached(py, || self.model.raw_outputs(&t).map_err(err))?;
        out.into_pyarray(py).reshape([n, self.model.config.outputs])
    }

    /// Offsets in pixels of the network's input for a batch f32 [N, 2, S, S]: [N, 4, 2]
    /// (regression outputs times the target scale, clamped to [-rho, rho]; classification: the
    /// most likely bins).
    fn predict<'py>(&self, py: Python<'py>, x: PyReadonlyArray4<'_, f32>) -> PyResult<Bound<'py, PyArray3<f32>>> {
        let (t, n) = self.input(&x)?;
        let rows = detached(py, || self.model.predict(t).map_err(err))?;
        let flat: Vec<f32> = rows.iter().flatten().copied().collect();
        flat.into_pyarray(py).reshape([n, 4, 2])
    }

    /// The network's configuration, as the file's metadata `config` holds it (JSON).
    #[getter]
    fn config_json(&self) -> String {
        homnet_train::checkpoint::config_json(&self.model.config)
    }

    /// "regression" or "classification".
    #[getter]
    fn head(&self) -> &'static str {
        self.model.head_name()
    }

    /// Classification bins per coordinate (None for regression).
    #[getter]
    fn bins(&self) -> Option<usize> {
        self.model.bins.map(|b| b.count)
    }

    /// The rho the model was trained with.
    #[getter]
    fn rho(&self) -> f32 {
        self.model.rho
    }

    /// Regression: pixels per output unit.
    #[getter]
    fn target_scale(&self) -> f32 {
        self.model.target_scale
    }

    /// True on the int8 engine.
    #[getter]
    fn is_int8(&self) -> bool {
        self.model.is_int8()
    }

    /// The file's name without `.safetensors`.
    #[getter]
    fn name(&self) -> String {
        self.model.name()
    }

    /// Input side in pixels.
    #[getter]
    fn input_side(&self) -> usize {
        self.model.config.input
    }
}

impl Model {
    fn input(&self, x: &PyReadonlyArray4<'_, f32>) -> PyResult<(Tensor, usize)> {
        let s = self.model.config.input;
        let shape = x.shape();
        if shape[1] != 2 || shape[2] != s || shape[3] != s {
            return Err(PyValueError::new_err(format!(
                "the input has shape {shape:?}, the model takes [N, 2, {s}, {s}]"
            )));
        }
        let data: Vec<f32> = x.as_array().iter().copied().collect();
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return Err(PyValueError::new_err(format!("the input holds {} at flat index {i}", data[i])));
        }
        Ok((Tensor::new(shape, data).map_err(core_err)?, shape[0]))
    }
}

/// The network's input for u8 patches of any shape: every pixel p as 2 (p / 255 - 0.5) in f32,
/// computed by homnet-core's own two functions (`u8_to_unit`, `normalize_input`), so the values
/// are the ones the trainer and the engines see.
#[pyfunction]
fn network_input<'py>(py: Python<'py>, patches: PyReadonlyArrayDyn<'py, u8>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    use homnet_core::model::heads::{normalize_input, u8_to_unit};
    let shape = patches.shape().to_vec();
    let data: Vec<f32> = patches.as_array().iter().map(|&p| normalize_input(u8_to_unit(p))).collect();
    data.into_pyarray(py).reshape(shape)
}

/// A preset's network as weights files describe it (the metadata `config` JSON).
#[pyfunction]
fn preset_config(name: &str) -> PyResult<String> {
    let cfg = homnet_core::model::NetConfig::by_name(name).map_err(core_err)?;
    Ok(homnet_train::checkpoint::config_json(&cfg))
}

/// Writes tensors from outside homnet as a `homnet-weights/2` file after checking them against
/// the network `config_json` describes (`homnet_train::import`); returns the tensors written.
#[pyfunction]
#[pyo3(signature = (path, config_json, head, rho, target_scale, tensors, provenance))]
#[allow(clippy::too_many_arguments)] // the Python call's arguments, one by one
fn write_weights(
    py: Python<'_>,
    path: PathBuf,
    config_json: &str,
    head: &str,
    rho: f32,
    target_scale: f32,
    tensors: HashMap<String, PyReadonlyArrayDyn<'_, f32>>,
    provenance: HashMap<String, String>,
) -> PyResult<usize> {
    let config = homnet_core::model::config::parse_net_config(config_json)
        .map_err(|e| PyValueError::new_err(format!("config: {e}")))?;
    let mut owned = BTreeMap::new();
    for (name, a) in &tensors {
        let data: Vec<f32> = a.as_array().iter().copied().collect();
        let t = Tensor::new(a.shape(), data).map_err(|e| PyValueError::new_err(format!("tensor '{name}': {e}")))?;
        owned.insert(name.clone(), t);
    }
    let what = homnet_train::import::Imported { config, head: head.to_string(), rho, target_scale };
    let provenance: BTreeMap<String, String> = provenance.into_iter().collect();
    detached(py, || homnet_train::import::write_imported(&path, &what, owned, &provenance).map_err(err))
}

/// `homnet quantize`: an int8 file from an f32 one, calibrated on pairs cut from `images`
/// (`stage_of`: the earlier stages' f32 files for a later cascade stage; `equalise`: a mobile
/// network's outlier channels scaled down first). Returns the file's size.
#[pyfunction]
#[pyo3(signature = (model, out, images, pairs, seed, stage_of, equalise))]
fn quantize(
    py: Python<'_>,
    model: PathBuf,
    out: PathBuf,
    images: Vec<PathBuf>,
    pairs: usize,
    seed: u64,
    stage_of: Vec<PathBuf>,
    equalise: bool,
) -> PyResult<usize> {
    if images.is_empty() {
        return Err(PyValueError::new_err("no calibration images given"));
    }
    detached(py, || {
        homnet_train::quantize::quantize_file(&model, &images, pairs, seed, &stage_of, equalise, &out).map_err(err)
    })
    .map(|r| r.bytes)
}

#[pymodule]
fn _homnet(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("HomnetError", m.py().get_type::<HomnetError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<Estimator>()?;
    m.add_class::<Generator>()?;
    m.add_class::<Model>()?;
    m.add_function(wrap_pyfunction!(load_gray, m)?)?;
    m.add_function(wrap_pyfunction!(read_safetensors, m)?)?;
    m.add_function(wrap_pyfunction!(network_input, m)?)?;
    m.add_function(wrap_pyfunction!(preset_config, m)?)?;
    m.add_function(wrap_pyfunction!(write_weights, m)?)?;
    m.add_function(wrap_pyfunction!(quantize, m)?)?;
    Ok(())
}
