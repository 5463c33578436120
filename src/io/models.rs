//! Model loading: takes a mesh path (`.ply` or `.obj`, any letter case) and gives a [`Mesh`]; takes a BOP
//! models folder (`models_info.json` + `obj_{id:06}.ply`) and gives a [`ModelSet`] of {id, mesh, info} in id
//! order, which is what rendering, training and evaluation all start from.

use super::models_info::{read_models_info_partial, ModelInfo};
use super::{obj, ply};
use crate::geometry::Mesh;
use crate::{Error, Result};
use std::path::{Path, PathBuf};

/// Loads a mesh, choosing the reader by extension (`.ply`, `.obj`, case-insensitive); any other extension is an
/// error naming the file.
pub fn load_mesh(path: impl AsRef<Path>) -> Result<Mesh> {
    let path = path.as_ref();
    let ext = path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase());
    match ext.as_deref() {
        Some("ply") => ply::read_ply(path),
        Some("obj") => obj::read_obj(path),
        Some(other) => {
            Err(Error::parse(path, "extension", format!("unsupported mesh format '.{other}' (expected .ply or .obj)")))
        }
        None => Err(Error::parse(path, "extension", "no file extension (expected .ply or .obj)")),
    }
}

/// One object of a dataset: its BOP id, its mesh (mm) and its models_info entry.
#[derive(Clone, Debug)]
pub struct Model {
    /// BOP object id (`obj_id`).
    pub id: u32,
    /// The mesh from `obj_{id:06}.ply`.
    pub mesh: Mesh,
    /// The entry of models_info.json for this id.
    pub info: ModelInfo,
}

/// All objects of a BOP models folder, sorted by id, so that a pipeline loads its models once and looks them
/// up by the `obj_id` of GT, targets and detections.
#[derive(Clone, Debug)]
pub struct ModelSet {
    /// The folder the models came from.
    pub dir: PathBuf,
    /// The models in increasing id order.
    pub models: Vec<Model>,
}

impl ModelSet {
    /// Loads every object listed in `dir/models_info.json` from `dir/obj_{id:06}.ply`. Entry fields the file
    /// leaves out (the bounding box, the diameter) are computed from the mesh, with a log note.
    pub fn load(dir: impl AsRef<Path>) -> Result<Self> {
        let dir = dir.as_ref();
        let infos = read_models_info_partial(dir.join("models_info.json"))?;
        Self::from_infos(dir, infos.into_iter())
    }

    /// Loads only the listed ids (each must be in models_info.json), for tasks that use a few objects.
    pub fn load_ids(dir: impl AsRef<Path>, ids: &[u32]) -> Result<Self> {
        let dir = dir.as_ref();
        let info_path = dir.join("models_info.json");
        let infos = read_models_info_partial(&info_path)?;
        if let Some(missing) = ids.iter().find(|id| !infos.contains_key(id)) {
            return Err(Error::parse(&info_path, format!("obj {missing}"), "object id not listed"));
        }
        Self::from_infos(dir, infos.into_iter().filter(|(id, _)| ids.contains(id)))
    }

    fn from_infos(dir: &Path, infos: impl Iterator<Item = (u32, ModelInfo)>) -> Result<Self> {
        let mut models = Vec::new();
        for (id, mut info) in infos {
            let mesh_path = Self::mesh_path(dir, id);
            let mesh = ply::read_ply(&mesh_path)?;
            let filled = info
                .fill_missing(&mesh)
                .map_err(|e| Error::parse(&mesh_path, "models_info fields from the mesh", e.to_string()))?;
            if !filled.is_empty() {
                log::info!(
                    "{}: obj {id} has no {}; computed from {}",
                    dir.join("models_info.json").display(),
                    filled.join(", "),
                    mesh_path.display()
                );
            }
            models.push(Model { id, mesh, info });
        }
        Ok(ModelSet { dir: dir.to_path_buf(), models })
    }

    /// BOP's file name for object `id`'s mesh in `dir`.
    pub fn mesh_path(dir: &Path, id: u32) -> PathBuf {
        dir.join(format!("obj_{id:06}.ply"))
    }

    /// The model with BOP id `id`, if loaded.
    pub fn get(&self, id: u32) -> Option<&Model> {
        self.models.binary_search_by_key(&id, |m| m.id).ok().map(|i| &self.models[i])
    }

    /// The loaded ids, increasing.
    pub fn ids(&self) -> Vec<u32> {
        self.models.iter().map(|m| m.id).collect()
    }

    /// Number of models.
    pub fn len(&self) -> usize {
        self.models.len()
    }

    /// True when no model was listed.
    pub fn is_empty(&self) -> bool {
        self.models.is_empty()
    }
}
