//! The MANO model: loading from `.npz` / data-only `.pkl`, validation, and precomputed quantities.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::Vector3;

use crate::error::{ManoError, Result};
use crate::npz::{NdArray, NdData, read_npz};
use crate::pickle;

/// Number of mesh vertices.
pub const NUM_VERTICES: usize = 778;
/// Number of joints (wrist + 15 finger joints).
pub const NUM_JOINTS: usize = 16;
/// Number of shape coefficients.
pub const NUM_BETAS: usize = 10;
/// Axis-angle hand pose length (15 joints × 3).
pub const HAND_POSE_DIM: usize = 45;
/// Pose-feature length (15 joints × 9).
pub const POSE_FEATURE_DIM: usize = 135;
/// MANO's kinematic tree: `PARENTS[j]` for `j ≥ 1` (the root has none).
pub const PARENTS: [usize; NUM_JOINTS] = [0, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14];
/// smplx / HaMeR / HaWoR fingertip vertex ids: thumb, index, middle, ring, pinky.
pub const FINGERTIP_VERTICES: [usize; 5] = [744, 320, 443, 554, 671];
/// manopth's (different) fingertip vertex ids, for reference only: thumb, index, middle, ring, pinky.
pub const MANOPTH_FINGERTIP_VERTICES: [usize; 5] = [745, 317, 444, 556, 673];

/// Which hand a model describes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    /// The right hand (`MANO_RIGHT`).
    Right,
    /// The left hand (`MANO_LEFT`).
    Left,
}

/// How to load a model file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoadOptions {
    /// The hand; `None` guesses from the file name (`LEFT` in it → left, otherwise right).
    pub side: Option<Side>,
    /// For a left model, negate `shapedirs[:, 0, :]` (the sign bug of the official `MANO_LEFT.pkl`, smplx
    /// issue #48; HaWoR applies the same fix). Has no effect on right models. Default `true`.
    pub fix_left_shapedirs: bool,
}

impl Default for LoadOptions {
    fn default() -> Self {
        Self { side: None, fix_left_shapedirs: true }
    }
}

/// A loaded MANO model (all arrays in `f64`, metres).
#[derive(Debug, Clone)]
pub struct ManoModel {
    /// Which hand.
    pub side: Side,
    /// Rest mesh T̄, one point per vertex.
    pub v_template: Vec<Vector3<f64>>,
    /// Shape basis S, row-major `[vertex][xyz][beta]` (778×3×10).
    pub shapedirs: Vec<f64>,
    /// Pose basis P, row-major `[vertex][xyz][feature]` (778×3×135).
    pub posedirs: Vec<f64>,
    /// Joint regressor 𝒥 as sparse rows: for each joint, `(vertex, weight)` pairs with non-zero weight.
    pub j_regressor: Vec<Vec<(usize, f64)>>,
    /// Skinning weights W, row-major `[vertex][joint]` (778×16).
    pub weights: Vec<[f64; NUM_JOINTS]>,
    /// Triangles (0-based vertex ids).
    pub faces: Vec<[u32; 3]>,
    /// PCA pose basis, row-major `[component][45]`; rows are components.
    pub hands_components: Vec<f64>,
    /// Mean hand pose μ (axis-angle of joints 1..15).
    pub hands_mean: [f64; HAND_POSE_DIM],
    /// Rest joints of the mean shape, `𝒥 · T̄`.
    pub(crate) j_template: [Vector3<f64>; NUM_JOINTS],
    /// Joint shape basis `𝒥 · S`, `[joint][beta]` → xyz.
    pub(crate) j_shapedirs: [[Vector3<f64>; NUM_BETAS]; NUM_JOINTS],
}

/// A source of named arrays (one model file), with the file's path for error messages.
struct Arrays {
    path: PathBuf,
    values: BTreeMap<String, std::result::Result<NdArray, String>>,
    chumpy: Vec<String>,
}

impl Arrays {
    fn get(&self, key: &str) -> Result<&NdArray> {
        if self.chumpy.iter().any(|k| k == key) {
            return Err(ManoError::Chumpy { path: self.path.clone(), key: key.to_string() });
        }
        match self.values.get(key) {
            None => Err(ManoError::MissingKey { path: self.path.clone(), key: key.to_string() }),
            Some(Err(reason)) => {
                Err(ManoError::BadValue { path: self.path.clone(), key: key.to_string(), reason: reason.clone() })
            }
            Some(Ok(a)) => Ok(a),
        }
    }

    /// A numeric array of an exact shape, checked for finiteness.
    fn numeric(&self, key: &str, shape: &[usize]) -> Result<&[f64]> {
        let a = self.get(key)?;
        if a.shape != shape {
            return Err(ManoError::BadShape {
                path: self.path.clone(),
                key: key.to_string(),
                found: a.shape.clone(),
                expected: format!("{shape:?}"),
            });
        }
        match &a.data {
            NdData::Numeric(v) => {
                if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                    return Err(self.bad(key, format!("element {i} is not finite")));
                }
                Ok(v)
            }
            NdData::Text(_) => Err(self.bad(key, "holds text, not numbers".to_string())),
        }
    }

    fn bad(&self, key: &str, reason: String) -> ManoError {
        ManoError::BadValue { path: self.path.clone(), key: key.to_string(), reason }
    }
}

impl ManoModel {
    /// Loads a model from a `.npz` archive or a chumpy-free `.pkl` (chosen by the file's first bytes).
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        Self::load_with(path, LoadOptions::default())
    }

    /// Loads a model with explicit [`LoadOptions`].
    pub fn load_with(path: impl AsRef<Path>, options: LoadOptions) -> Result<Self> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| ManoError::Io { path: path.to_path_buf(), source })?;
        let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
        let is_zip = bytes.starts_with(b"PK");
        let is_pickle = bytes.first() == Some(&0x80) || ext == "pkl" || ext == "pickle";
        let arrays = if is_zip || (ext == "npz" && !bytes.starts_with(&[0x80])) {
            drop(bytes);
            let values = read_npz(path)?.into_iter().map(|(k, v)| (k, Ok(v))).collect();
            Arrays { path: path.to_path_buf(), values, chumpy: Vec::new() }
        } else if is_pickle {
            Self::pickle_arrays(path, &bytes)?
        } else {
            return Err(ManoError::UnknownFormat { path: path.to_path_buf() });
        };
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("").to_ascii_uppercase();
        let side = options.side.unwrap_or(if name.contains("LEFT") { Side::Left } else { Side::Right });
        Self::from_arrays(&arrays, side, options.fix_left_shapedirs)
    }

    fn pickle_arrays(path: &Path, bytes: &[u8]) -> Result<Arrays> {
        let root = pickle::unpickle(bytes).map_err(|e| ManoError::Pickle {
            path: path.to_path_buf(),
            offset: e.offset,
            reason: e.reason,
        })?;
        let entries = pickle::dict_entries(&root).map_err(|reason| ManoError::Pickle {
            path: path.to_path_buf(),
            offset: 0,
            reason,
        })?;
        let mut values = BTreeMap::new();
        let mut chumpy = Vec::new();
        for (k, v) in entries {
            if v.is_chumpy() {
                chumpy.push(k);
                continue;
            }
            values.insert(k, pickle::to_ndarray(&v));
        }
        // A chumpy file is reported as such even before any other problem (shapes, missing keys).
        if let Some(key) = chumpy.first() {
            return Err(ManoError::Chumpy { path: path.to_path_buf(), key: key.clone() });
        }
        Ok(Arrays { path: path.to_path_buf(), values, chumpy })
    }

    fn from_arrays(a: &Arrays, side: Side, fix_left_shapedirs: bool) -> Result<Self> {
        let nv = NUM_VERTICES;
        let nj = NUM_JOINTS;
        let vt = a.numeric("v_template", &[nv, 3])?;
        let v_template: Vec<Vector3<f64>> = vt.chunks_exact(3).map(|c| Vector3::new(c[0], c[1], c[2])).collect();
        let mut shapedirs = a.numeric("shapedirs", &[nv, 3, NUM_BETAS])?.to_vec();
        if side == Side::Left && fix_left_shapedirs {
            for v in 0..nv {
                for l in 0..NUM_BETAS {
                    shapedirs[v * 3 * NUM_BETAS + l] *= -1.0;
                }
            }
        }
        let posedirs = a.numeric("posedirs", &[nv, 3, POSE_FEATURE_DIM])?.to_vec();
        let jreg = a.numeric("J_regressor", &[nj, nv])?;
        let j_regressor: Vec<Vec<(usize, f64)>> = (0..nj)
            .map(|j| (0..nv).filter_map(|v| Some((v, jreg[j * nv + v])).filter(|(_, w)| *w != 0.0)).collect())
            .collect();
        if let Some(j) = j_regressor.iter().position(Vec::is_empty) {
            return Err(a.bad("J_regressor", format!("row {j} is all zeros")));
        }
        let w = a.numeric("weights", &[nv, nj])?;
        let weights: Vec<[f64; NUM_JOINTS]> = w
            .chunks_exact(nj)
            .map(|c| {
                let mut r = [0.0; NUM_JOINTS];
                r.copy_from_slice(c);
                r
            })
            .collect();
        if let Some(v) = weights.iter().position(|r| (r.iter().sum::<f64>() - 1.0).abs() > 1e-3) {
            return Err(a.bad("weights", format!("row {v} does not sum to 1")));
        }
        let kt = a.numeric("kintree_table", &[2, nj])?;
        for j in 1..nj {
            if kt[j] != PARENTS[j] as f64 {
                return Err(a.bad(
                    "kintree_table",
                    format!("parent of joint {j} is {}, MANO's tree has {}", kt[j], PARENTS[j]),
                ));
            }
        }
        let fa = a.get("f")?;
        if fa.shape.len() != 2 || fa.shape[1] != 3 {
            return Err(ManoError::BadShape {
                path: a.path.clone(),
                key: "f".into(),
                found: fa.shape.clone(),
                expected: "[F, 3]".into(),
            });
        }
        let f = a.numeric("f", &fa.shape.clone())?;
        if f.iter().any(|&x| x < 0.0 || x >= nv as f64 || x.fract() != 0.0) {
            return Err(a.bad("f", "holds an invalid vertex index".into()));
        }
        let faces = f.chunks_exact(3).map(|c| [c[0] as u32, c[1] as u32, c[2] as u32]).collect();
        let hc = a.get("hands_components")?;
        if hc.shape.len() != 2 || hc.shape[1] != HAND_POSE_DIM || hc.shape[0] == 0 || hc.shape[0] > HAND_POSE_DIM {
            return Err(ManoError::BadShape {
                path: a.path.clone(),
                key: "hands_components".into(),
                found: hc.shape.clone(),
                expected: "[K, 45] with 1 ≤ K ≤ 45".into(),
            });
        }
        let hands_components = a.numeric("hands_components", &hc.shape.clone())?.to_vec();
        let hm = a.numeric("hands_mean", &[HAND_POSE_DIM])?;
        let mut hands_mean = [0.0; HAND_POSE_DIM];
        hands_mean.copy_from_slice(hm);

        let mut j_template = [Vector3::zeros(); NUM_JOINTS];
        let mut j_shapedirs = [[Vector3::zeros(); NUM_BETAS]; NUM_JOINTS];
        for j in 0..nj {
            for &(v, wt) in &j_regressor[j] {
                j_template[j] += wt * v_template[v];
                for l in 0..NUM_BETAS {
                    let s = &shapedirs[v * 3 * NUM_BETAS..];
                    j_shapedirs[j][l] += wt * Vector3::new(s[l], s[NUM_BETAS + l], s[2 * NUM_BETAS + l]);
                }
            }
        }
        Ok(Self {
            side,
            v_template,
            shapedirs,
            posedirs,
            j_regressor,
            weights,
            faces,
            hands_components,
            hands_mean,
            j_template,
            j_shapedirs,
        })
    }

    /// Number of PCA components stored in the file.
    pub fn num_pca_components(&self) -> usize {
        self.hands_components.len() / HAND_POSE_DIM
    }

    /// The shape-blend direction of vertex `v`, beta `l`.
    #[inline]
    pub(crate) fn shapedir(&self, v: usize, l: usize) -> Vector3<f64> {
        let s = &self.shapedirs[v * 3 * NUM_BETAS..(v + 1) * 3 * NUM_BETAS];
        Vector3::new(s[l], s[NUM_BETAS + l], s[2 * NUM_BETAS + l])
    }

    /// Rest joints `𝒥 (T̄ + S β)` for the given shape (zero-padded to 10 betas).
    pub fn rest_joints(&self, betas: &[f64]) -> [Vector3<f64>; NUM_JOINTS] {
        let mut j = self.j_template;
        for (jj, out) in j.iter_mut().enumerate() {
            for (l, b) in betas.iter().take(NUM_BETAS).enumerate() {
                *out += self.j_shapedirs[jj][l] * *b;
            }
        }
        j
    }
}
