//! The dataset on disk (zarr v3 through `zarrs`, Blosc-zstd(3) + shuffle
//! chunks of 100 frames like the authors') and its atomic episode commit.
//!
//! The root `zarr.json` carries consolidated metadata: every array's
//! metadata, shapes included, plus the list of committed episodes. zarr
//! (Python, ≥ 3) and zarrs read a hierarchy through it when present, so the
//! root file alone says what the dataset holds, and replacing it is the
//! commit point. A commit:
//!
//! 1. writes the chunks covering the new frames (and the `episode_ends`
//!    chunk holding the new end). Every file is written to `<key>.tmp` and
//!    renamed over the old one, so the chunk shared with the previous
//!    episode is replaced whole, its committed frames unchanged; chunks
//!    beyond the committed shape are invisible to readers of the old root;
//! 2. fsyncs the directories those renames touched;
//! 3. renames a new root `zarr.json` (new shapes, new episode list) into
//!    place: **the commit**;
//! 4. rewrites each array's own `zarr.json` for readers that ignore
//!    consolidated metadata.
//!
//! A crash before 3 leaves the previous root, which describes only data
//! that was never touched; a crash during 4 leaves per-array files that
//! disagree with the root, which [`Dataset::open`] rewrites from the root
//! (it also removes stray `*.tmp` files). The recorder is the dataset's only
//! writer while it runs.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use cordvip_proto::JOINT_COUNT;
use serde_json::{Value, json};
use zarrs::array::codec::{BloscCodec, BloscCompressionLevel, BloscCompressor, BloscShuffleMode};
use zarrs::array::{Array, ArrayBuilder, ArrayMetadata, ArraySubset, data_type};
use zarrs::filesystem::FilesystemStore;
use zarrs::group::{Group, GroupBuilder};
use zarrs::metadata::v3::{AdditionalFieldV3, GroupMetadataV3};
use zarrs::metadata::{GroupMetadata, NodeMetadata};
use zarrs::storage::storage_adapter::atomic_write::AtomicWriteStorageAdapter;

use super::{Episode, OBJECT_POSE_WIDTH, RecordingError};

/// Frames per chunk along T, as the authors' datasets.
pub const CHUNK_FRAMES: u64 = 100;
/// Episode ends per chunk of `meta/episode_ends`.
pub const EPISODE_ENDS_CHUNK: u64 = 1024;
/// Root attribute marking a dataset this recorder wrote (and may append
/// to), with the committed episode ids.
pub const RECORDING_ATTR: &str = "cordvip_recording";
/// Root attribute the training package reads ("fps" | "fixed").
pub const HAND_SAMPLING_ATTR: &str = "hand_sampling_mode";
const LAYOUT_VERSION: u64 = 1;
const EPISODE_ENDS_PATH: &str = "meta/episode_ends";

type Store = AtomicWriteStorageAdapter<FilesystemStore>;

/// The committed state, as the root `zarr.json` describes it.
#[derive(Debug, Clone, Default)]
struct Committed {
    frames: u64,
    episode_ends: Vec<i64>,
    episode_ids: Vec<String>,
    /// `data/<key>` → metadata.
    arrays: BTreeMap<String, ArrayMetadata>,
    episode_ends_metadata: Option<ArrayMetadata>,
    hand_sampling_mode: Option<String>,
}

/// A recording dataset open for appending episodes.
pub struct Dataset {
    path: PathBuf,
    store: Arc<Store>,
    committed: Committed,
}

/// One array of an episode: key under `data/`, per-frame shape, values.
struct EpisodeArray<'a> {
    key: &'static str,
    frame_shape: Vec<u64>,
    values: std::borrow::Cow<'a, [f32]>,
}

impl Dataset {
    /// Opens the dataset at `path`, creating the folder if needed, and
    /// recovers from an interrupted commit. Refuses a folder that holds
    /// something other than a dataset this recorder wrote.
    pub fn open(path: &Path) -> Result<Self, RecordingError> {
        let fail = |reason: String| RecordingError::Dataset {
            path: path.display().to_string(),
            reason,
        };
        std::fs::create_dir_all(path).map_err(|e| fail(format!("cannot create: {e}")))?;
        remove_temporaries(path).map_err(|e| fail(format!("cannot clean up: {e}")))?;
        let filesystem = FilesystemStore::new(path).map_err(|e| fail(e.to_string()))?;
        let store = Arc::new(AtomicWriteStorageAdapter::new(Arc::new(filesystem)));
        let mut dataset = Self {
            path: path.to_owned(),
            store,
            committed: Committed::default(),
        };
        if path.join("zarr.json").exists() {
            dataset.committed = dataset.read_committed()?;
            dataset.store_node_metadata()?;
        } else {
            // A first commit that never reached its root leaves only our
            // own folders behind; anything else is someone else's data.
            for entry in std::fs::read_dir(path).map_err(|e| fail(e.to_string()))? {
                let name = entry.map_err(|e| fail(e.to_string()))?.file_name();
                if name != "data" && name != "meta" {
                    return Err(fail(format!(
                        "is not empty ({name:?}) and not a zarr dataset; refusing to record into it"
                    )));
                }
            }
        }
        Ok(dataset)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn episodes(&self) -> usize {
        self.committed.episode_ends.len()
    }

    pub fn frames(&self) -> u64 {
        self.committed.frames
    }

    pub fn episode_ids(&self) -> &[String] {
        &self.committed.episode_ids
    }

    /// Appends `episode` atomically (see the module documentation).
    pub fn commit(&mut self, episode: &Episode) -> Result<(), RecordingError> {
        let arrays = episode_arrays(episode)?;
        self.check_schema(&arrays, episode)?;
        let start = self.committed.frames;
        let end = start + episode.frames as u64;
        let mut next = self.committed.clone();

        let mut written: Vec<Array<Store>> = Vec::new();
        for array in &arrays {
            let path = format!("/data/{}", array.key);
            let mut zarr = match self.committed.arrays.get(&format!("data/{}", array.key)) {
                Some(metadata) => {
                    Array::new_with_metadata(self.store.clone(), &path, metadata.clone())
                        .map_err(|e| self.zarr_error(&path, e))?
                }
                None => new_f32_array(self.store.clone(), &path, &array.frame_shape)
                    .map_err(|e| self.zarr_error(&path, e))?,
            };
            let shape: Vec<u64> = std::iter::once(end)
                .chain(array.frame_shape.iter().copied())
                .collect();
            zarr.set_shape(shape)
                .map_err(|e| self.zarr_error(&path, e))?;
            let subset: Vec<std::ops::Range<u64>> = std::iter::once(start..end)
                .chain(array.frame_shape.iter().map(|&d| 0..d))
                .collect();
            zarr.store_array_subset(&subset, array.values.as_ref())
                .map_err(|e| self.zarr_error(&path, e))?;
            next.arrays
                .insert(format!("data/{}", array.key), zarr.metadata().clone());
            written.push(zarr);
        }

        let episode_index = self.committed.episode_ends.len() as u64;
        let ends_path = format!("/{EPISODE_ENDS_PATH}");
        let mut ends = match &self.committed.episode_ends_metadata {
            Some(metadata) => {
                Array::new_with_metadata(self.store.clone(), &ends_path, metadata.clone())
                    .map_err(|e| self.zarr_error(&ends_path, e))?
            }
            None => ArrayBuilder::new(vec![0], vec![EPISODE_ENDS_CHUNK], data_type::int64(), 0i64)
                .build(self.store.clone(), &ends_path)
                .map_err(|e| self.zarr_error(&ends_path, e))?,
        };
        ends.set_shape(vec![episode_index + 1])
            .map_err(|e| self.zarr_error(&ends_path, e))?;
        let end_i64 = i64::try_from(end).map_err(|_| self.fail("too many frames"))?;
        ends.store_array_subset(
            &ArraySubset::new_with_start_shape(vec![episode_index], vec![1])
                .map_err(|e| self.zarr_error(&ends_path, e))?,
            &[end_i64],
        )
        .map_err(|e| self.zarr_error(&ends_path, e))?;
        next.episode_ends_metadata = Some(ends.metadata().clone());
        next.episode_ends.push(end_i64);
        next.episode_ids.push(episode.episode_id.clone());
        next.frames = end;
        if let Some(clouds) = &episode.clouds {
            next.hand_sampling_mode = Some(clouds.hand_sampling_mode.clone());
        }

        // Chunk renames must be durable before the root that points at
        // them is.
        let mut touched: Vec<PathBuf> = arrays
            .iter()
            .flat_map(|a| {
                let chunks = self.path.join("data").join(a.key).join("c");
                (start / CHUNK_FRAMES..=(end - 1) / CHUNK_FRAMES)
                    .map(move |i| chunks.join(i.to_string()))
            })
            .collect();
        touched.push(self.path.join(EPISODE_ENDS_PATH).join("c"));
        for dir in &touched {
            sync_tree(dir)
                .map_err(|e| self.fail(&format!("cannot sync {}: {e}", dir.display())))?;
        }

        self.store_root(&next)?;
        self.committed = next;
        self.store_node_metadata()
    }

    fn check_schema(
        &self,
        arrays: &[EpisodeArray<'_>],
        episode: &Episode,
    ) -> Result<(), RecordingError> {
        if episode.frames == 0 {
            return Err(RecordingError::Episode {
                episode_id: episode.episode_id.clone(),
                reason: "has no frames".to_owned(),
            });
        }
        if self.committed.episode_ids.contains(&episode.episode_id) {
            return Err(RecordingError::Episode {
                episode_id: episode.episode_id.clone(),
                reason: "is already in the dataset".to_owned(),
            });
        }
        for array in arrays {
            let expected = array.frame_shape.iter().product::<u64>() * episode.frames as u64;
            if array.values.len() as u64 != expected {
                return Err(RecordingError::Schema {
                    key: array.key.to_owned(),
                    reason: format!(
                        "{} values for {} frames of {:?}",
                        array.values.len(),
                        episode.frames,
                        array.frame_shape
                    ),
                });
            }
        }
        if self.committed.arrays.is_empty() {
            return Ok(());
        }
        let episode_keys: Vec<String> = arrays.iter().map(|a| format!("data/{}", a.key)).collect();
        for key in self.committed.arrays.keys() {
            if !episode_keys.contains(key) {
                return Err(RecordingError::Schema {
                    key: key.trim_start_matches("data/").to_owned(),
                    reason: "the dataset records it but this episode has none".to_owned(),
                });
            }
        }
        for array in arrays {
            let key = format!("data/{}", array.key);
            let Some(ArrayMetadata::V3(metadata)) = self.committed.arrays.get(&key) else {
                return Err(RecordingError::Schema {
                    key: array.key.to_owned(),
                    reason: "this episode has it but the dataset does not record it".to_owned(),
                });
            };
            if metadata.shape.get(1..) != Some(array.frame_shape.as_slice()) {
                return Err(RecordingError::Schema {
                    key: array.key.to_owned(),
                    reason: format!(
                        "per-frame shape {:?} differs from the dataset's {:?}",
                        array.frame_shape,
                        metadata.shape.get(1..).unwrap_or_default()
                    ),
                });
            }
        }
        Ok(())
    }

    fn store_root(&self, committed: &Committed) -> Result<(), RecordingError> {
        let mut attributes = serde_json::Map::new();
        attributes.insert(
            RECORDING_ATTR.to_owned(),
            json!({"version": LAYOUT_VERSION, "episode_ids": committed.episode_ids}),
        );
        if let Some(mode) = &committed.hand_sampling_mode {
            attributes.insert(HAND_SAMPLING_ATTR.to_owned(), Value::String(mode.clone()));
        }
        // Flat keys in sorted order: zarr-python nests them by grouping
        // consecutive keys of one parent, so an unordered map (zarrs's own
        // `ConsolidatedMetadata` is a HashMap) can hide arrays from it.
        let mut nodes: BTreeMap<String, Value> = BTreeMap::new();
        let group = serde_json::to_value(GroupMetadataV3::new())
            .map_err(|e| self.fail(&format!("group metadata: {e}")))?;
        nodes.insert("data".to_owned(), group.clone());
        nodes.insert("meta".to_owned(), group);
        let arrays = committed
            .arrays
            .iter()
            .map(|(key, metadata)| (key.as_str(), metadata))
            .chain(
                committed
                    .episode_ends_metadata
                    .iter()
                    .map(|m| (EPISODE_ENDS_PATH, m)),
            );
        for (key, metadata) in arrays {
            let value = serde_json::to_value(metadata)
                .map_err(|e| self.fail(&format!("{key} metadata: {e}")))?;
            nodes.insert(key.to_owned(), value);
        }
        let metadata: serde_json::Map<String, Value> = nodes.into_iter().collect();
        let mut root = GroupMetadataV3::new();
        root.attributes = attributes;
        root.additional_fields.insert(
            "consolidated_metadata".to_owned(),
            AdditionalFieldV3::new(json!({"kind": "inline", "metadata": metadata}), false),
        );
        Group::new_with_metadata(self.store.clone(), "/", GroupMetadata::V3(root))
            .map_err(|e| self.zarr_error("/", e))?
            .store_metadata()
            .map_err(|e| self.zarr_error("/", e))?;
        std::fs::File::open(&self.path)
            .and_then(|dir| dir.sync_all())
            .map_err(|e| self.fail(&format!("cannot sync: {e}")))
    }

    /// Writes every group's and array's own `zarr.json` from the committed
    /// root.
    fn store_node_metadata(&self) -> Result<(), RecordingError> {
        if self.committed.episode_ids.is_empty() {
            return Ok(());
        }
        for group in ["/data", "/meta"] {
            GroupBuilder::new()
                .build(self.store.clone(), group)
                .and_then(|g| Ok(g.store_metadata()?))
                .map_err(|e| self.zarr_error(group, e))?;
        }
        let mut nodes: Vec<(&str, &ArrayMetadata)> = self
            .committed
            .arrays
            .iter()
            .map(|(key, metadata)| (key.as_str(), metadata))
            .collect();
        if let Some(metadata) = &self.committed.episode_ends_metadata {
            nodes.push((EPISODE_ENDS_PATH, metadata));
        }
        for (key, metadata) in nodes {
            let path = format!("/{key}");
            Array::new_with_metadata(self.store.clone(), &path, metadata.clone())
                .map_err(|e| self.zarr_error(&path, e))?
                .store_metadata()
                .map_err(|e| self.zarr_error(&path, e))?;
        }
        Ok(())
    }

    fn read_committed(&self) -> Result<Committed, RecordingError> {
        let root = Group::open(self.store.clone(), "/").map_err(|e| self.zarr_error("/", e))?;
        let record = root.attributes().get(RECORDING_ATTR).ok_or_else(|| {
            self.fail("was not written by the edge recorder; refusing to append to it")
        })?;
        let episode_ids: Vec<String> = record
            .get("episode_ids")
            .and_then(Value::as_array)
            .map(|ids| {
                ids.iter()
                    .filter_map(|v| v.as_str().map(str::to_owned))
                    .collect()
            })
            .unwrap_or_default();
        let consolidated = root
            .consolidated_metadata()
            .ok_or_else(|| self.fail("root zarr.json has no consolidated metadata"))?;
        let mut committed = Committed {
            episode_ids,
            hand_sampling_mode: root
                .attributes()
                .get(HAND_SAMPLING_ATTR)
                .and_then(Value::as_str)
                .map(str::to_owned),
            ..Committed::default()
        };
        for (key, node) in consolidated.metadata {
            let key = key.trim_start_matches('/').to_owned();
            if let NodeMetadata::Array(metadata) = node {
                if key == EPISODE_ENDS_PATH {
                    committed.episode_ends_metadata = Some(metadata);
                } else if key.starts_with("data/") {
                    committed.arrays.insert(key, metadata);
                }
            }
        }
        let ends_metadata = committed
            .episode_ends_metadata
            .clone()
            .ok_or_else(|| self.fail("has no meta/episode_ends"))?;
        let ends_path = format!("/{EPISODE_ENDS_PATH}");
        let ends = Array::new_with_metadata(self.store.clone(), &ends_path, ends_metadata)
            .map_err(|e| self.zarr_error(&ends_path, e))?;
        let count = ends.shape().first().copied().unwrap_or(0);
        committed.episode_ends = ends
            .retrieve_array_subset::<Vec<i64>>(&ArraySubset::new_with_shape(vec![count]))
            .map_err(|e| self.zarr_error(&ends_path, e))?;
        committed.frames = committed
            .episode_ends
            .last()
            .map_or(0, |&e| e.max(0) as u64);
        if committed.episode_ids.len() != committed.episode_ends.len() {
            return Err(self.fail("the episode list and meta/episode_ends disagree"));
        }
        for (key, metadata) in &committed.arrays {
            let ArrayMetadata::V3(v3) = metadata else {
                return Err(self.fail(&format!("{key} is not zarr v3")));
            };
            if v3.shape.first().copied() != Some(committed.frames) {
                return Err(self.fail(&format!(
                    "{key} has {:?} frames, meta/episode_ends says {}",
                    v3.shape.first(),
                    committed.frames
                )));
            }
        }
        Ok(committed)
    }

    fn fail(&self, reason: &str) -> RecordingError {
        RecordingError::Dataset {
            path: self.path.display().to_string(),
            reason: reason.to_owned(),
        }
    }

    fn zarr_error(&self, node: &str, error: impl std::fmt::Display) -> RecordingError {
        self.fail(&format!("{node}: {error}"))
    }
}

fn episode_arrays(episode: &Episode) -> Result<Vec<EpisodeArray<'_>>, RecordingError> {
    let joints = JOINT_COUNT as u64;
    let mut arrays = vec![
        EpisodeArray {
            key: "joint_state",
            frame_shape: vec![joints],
            values: episode.joint_state.as_slice().into(),
        },
        EpisodeArray {
            key: "joint_action",
            frame_shape: vec![joints],
            values: episode.joint_action.as_slice().into(),
        },
    ];
    if let Some(poses) = episode.object_pose_rows() {
        arrays.push(EpisodeArray {
            key: "object_pose",
            frame_shape: vec![OBJECT_POSE_WIDTH as u64],
            values: poses.into(),
        });
    }
    if let Some(clouds) = &episode.clouds {
        arrays.push(EpisodeArray {
            key: "hand_point_cloud",
            frame_shape: vec![clouds.hand_points_per_frame as u64, 3],
            values: clouds.hand.as_slice().into(),
        });
        if clouds.object_points_per_frame > 0 {
            arrays.push(EpisodeArray {
                key: "object_point_cloud",
                frame_shape: vec![clouds.object_points_per_frame as u64, 3],
                values: clouds.object.as_slice().into(),
            });
            arrays.push(EpisodeArray {
                key: "contact_map",
                frame_shape: vec![clouds.object_points_per_frame as u64],
                values: clouds.contact.as_slice().into(),
            });
        }
    }
    if let Some(bad) = arrays
        .iter()
        .find(|a| a.values.iter().any(|v| !v.is_finite()))
    {
        return Err(RecordingError::Schema {
            key: bad.key.to_owned(),
            reason: "has NaN or infinite values".to_owned(),
        });
    }
    Ok(arrays)
}

/// A float32 array of `[0, frame_shape…]`, chunked [`CHUNK_FRAMES`] along T
/// and Blosc-zstd(3) + byte shuffle compressed, as the authors' datasets.
fn new_f32_array(
    store: Arc<Store>,
    path: &str,
    frame_shape: &[u64],
) -> Result<Array<Store>, String> {
    let shape: Vec<u64> = std::iter::once(0)
        .chain(frame_shape.iter().copied())
        .collect();
    let chunks: Vec<u64> = std::iter::once(CHUNK_FRAMES)
        .chain(frame_shape.iter().copied())
        .collect();
    let level = BloscCompressionLevel::try_from(3u8).map_err(|l| format!("blosc level {l}"))?;
    let blosc = BloscCodec::new(
        BloscCompressor::Zstd,
        level,
        None,
        BloscShuffleMode::Shuffle,
        Some(std::mem::size_of::<f32>()),
    )
    .map_err(|e| e.to_string())?;
    ArrayBuilder::new(shape, chunks, data_type::float32(), 0.0f32)
        .bytes_to_bytes_codecs(vec![Arc::new(blosc)])
        .build(store, path)
        .map_err(|e| e.to_string())
}

/// Deletes `*.tmp` files an interrupted atomic write left behind.
fn remove_temporaries(dir: &Path) -> std::io::Result<()> {
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        let path = entry.path();
        if entry.file_type()?.is_dir() {
            remove_temporaries(&path)?;
        } else if path.extension().is_some_and(|e| e == "tmp") {
            std::fs::remove_file(&path)?;
        }
    }
    Ok(())
}

/// fsyncs `dir`, every directory below it, and its ancestors within the
/// dataset (new directories must reach their parents' entries too).
fn sync_tree(dir: &Path) -> std::io::Result<()> {
    if !dir.exists() {
        return Ok(());
    }
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        if entry.file_type()?.is_dir() {
            sync_tree(&entry.path())?;
        }
    }
    std::fs::File::open(dir)?.sync_all()?;
    let mut parent = dir.parent();
    for _ in 0..4 {
        let Some(p) = parent else { break };
        // A relative path's last parent is "": the current directory.
        if p.as_os_str().is_empty() {
            std::fs::File::open(".")?.sync_all()?;
            break;
        }
        std::fs::File::open(p)?.sync_all()?;
        parent = p.parent();
    }
    Ok(())
}

/// Reading committed data back, for checks and tools.
impl Dataset {
    /// The committed values of `data/<key>`, row-major, with its shape.
    pub fn read_f32(&self, key: &str) -> Result<(Vec<u64>, Vec<f32>), RecordingError> {
        let full = format!("data/{key}");
        let metadata = self
            .committed
            .arrays
            .get(&full)
            .ok_or_else(|| self.fail(&format!("has no {full}")))?;
        let path = format!("/{full}");
        let array = Array::new_with_metadata(self.store.clone(), &path, metadata.clone())
            .map_err(|e| self.zarr_error(&path, e))?;
        let shape = array.shape().to_vec();
        let subset: Vec<std::ops::Range<u64>> = shape.iter().map(|&d| 0..d).collect();
        let values = array
            .retrieve_array_subset::<Vec<f32>>(&subset)
            .map_err(|e| self.zarr_error(&path, e))?;
        Ok((shape, values))
    }

    pub fn episode_ends(&self) -> &[i64] {
        &self.committed.episode_ends
    }

    pub fn hand_sampling_mode(&self) -> Option<&str> {
        self.committed.hand_sampling_mode.as_deref()
    }

    /// `data/` keys this dataset records.
    pub fn keys(&self) -> Vec<String> {
        self.committed
            .arrays
            .keys()
            .map(|k| k.trim_start_matches("data/").to_owned())
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Isometry3;

    use super::*;
    use crate::recording::{EpisodeClouds, ObjectTrackData};

    #[test]
    fn a_relative_dataset_path_is_synced_up_to_the_current_directory() {
        // `cargo test` runs in the crate's folder, which holds `src/recording`: its parents
        // are `src` and then "", which names the current directory.
        sync_tree(Path::new("src/recording")).unwrap();
    }

    /// An episode of `frames` frames whose values encode (episode, frame).
    fn episode(id: &str, index: usize, frames: usize, with_clouds: bool) -> Episode {
        let value = |k: usize| (index * 1000 + k) as f32;
        let joints = |k: usize| vec![value(k); JOINT_COUNT];
        let clouds = with_clouds.then(|| EpisodeClouds {
            hand_points_per_frame: 4,
            hand: (0..frames).flat_map(|k| vec![value(k); 12]).collect(),
            object_points_per_frame: 2,
            object: (0..frames).flat_map(|k| vec![-value(k); 6]).collect(),
            contact: (0..frames).flat_map(|_| vec![0.25; 2]).collect(),
            hand_sampling_mode: "fixed".into(),
        });
        Episode {
            episode_id: id.into(),
            frames,
            joint_state: (0..frames).flat_map(joints).collect(),
            joint_action: (0..frames).flat_map(|k| joints(k + 1)).collect(),
            objects: vec![ObjectTrackData {
                object_id: "cup".into(),
                object_in_base: (0..frames)
                    .map(|k| Isometry3::translation(f64::from(value(k)), 0.0, 0.0))
                    .collect(),
            }],
            clouds,
        }
    }

    fn column0(dataset: &Dataset, key: &str) -> Vec<f32> {
        let (shape, values) = dataset.read_f32(key).unwrap();
        let row: u64 = shape[1..].iter().product();
        values.iter().step_by(row as usize).copied().collect()
    }

    #[test]
    fn episodes_append_across_chunk_boundaries_and_reopen() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rec.zarr");
        let mut dataset = Dataset::open(&path).unwrap();
        assert_eq!(dataset.episodes(), 0);
        // 130 frames then 90: the second episode starts inside chunk 1 and
        // ends in chunk 2.
        dataset.commit(&episode("a", 1, 130, true)).unwrap();
        dataset.commit(&episode("b", 2, 90, true)).unwrap();
        drop(dataset);

        let dataset = Dataset::open(&path).unwrap();
        assert_eq!(dataset.episode_ends(), [130, 220]);
        assert_eq!(dataset.episode_ids(), ["a", "b"]);
        assert_eq!(dataset.hand_sampling_mode(), Some("fixed"));
        let state = column0(&dataset, "joint_state");
        assert_eq!(state.len(), 220);
        assert_eq!(
            (state[0], state[129], state[130], state[219]),
            (1000.0, 1129.0, 2000.0, 2089.0)
        );
        assert_eq!(column0(&dataset, "joint_action")[129], 1130.0);
        assert_eq!(column0(&dataset, "object_pose")[130], 2000.0);
        let (shape, _) = dataset.read_f32("hand_point_cloud").unwrap();
        assert_eq!(shape, [220, 4, 3]);
        assert_eq!(column0(&dataset, "object_point_cloud")[219], -2089.0);
        let mut keys = dataset.keys();
        keys.sort();
        assert_eq!(
            keys,
            [
                "contact_map",
                "hand_point_cloud",
                "joint_action",
                "joint_state",
                "object_point_cloud",
                "object_pose"
            ]
        );
    }

    #[test]
    fn a_commit_interrupted_before_its_root_leaves_the_previous_episodes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rec.zarr");
        let mut dataset = Dataset::open(&path).unwrap();
        dataset.commit(&episode("a", 1, 150, false)).unwrap();
        let root_before = std::fs::read(path.join("zarr.json")).unwrap();
        // The third episode's chunks and per-array metadata all land, then
        // the process dies before the root is replaced (and leaves a
        // half-written temporary file behind).
        dataset.commit(&episode("b", 2, 120, false)).unwrap();
        drop(dataset);
        std::fs::write(path.join("zarr.json"), &root_before).unwrap();
        std::fs::write(path.join("data/joint_state/c/2/0.tmp"), b"torn").unwrap();

        let mut dataset = Dataset::open(&path).unwrap();
        assert_eq!(dataset.episode_ends(), [150]);
        assert!(!path.join("data/joint_state/c/2/0.tmp").exists());
        let metadata: Value = serde_json::from_slice(
            &std::fs::read(path.join("data/joint_state/zarr.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(
            metadata["shape"],
            json!([150, 22]),
            "per-array metadata follows the root again"
        );
        assert_eq!(column0(&dataset, "joint_state")[149], 1149.0);

        dataset.commit(&episode("c", 3, 60, false)).unwrap();
        let state = column0(&dataset, "joint_state");
        assert_eq!(dataset.episode_ends(), [150, 210]);
        assert_eq!(
            (state[149], state[150], state[209]),
            (1149.0, 3000.0, 3059.0)
        );
    }

    #[test]
    fn every_episode_must_have_the_datasets_arrays() {
        let dir = tempfile::tempdir().unwrap();
        let mut dataset = Dataset::open(dir.path()).unwrap();
        dataset.commit(&episode("a", 1, 10, true)).unwrap();
        let err = dataset.commit(&episode("b", 2, 10, false)).unwrap_err();
        assert!(err.to_string().contains("the dataset records it"), "{err}");
        let mut fewer_points = episode("b", 2, 10, true);
        if let Some(clouds) = &mut fewer_points.clouds {
            clouds.hand_points_per_frame = 2;
            clouds.hand.truncate(10 * 6);
        }
        let err = dataset.commit(&fewer_points).unwrap_err();
        assert!(err.to_string().contains("per-frame shape"), "{err}");
        let err = dataset.commit(&episode("a", 3, 10, true)).unwrap_err();
        assert!(err.to_string().contains("already"), "{err}");
        let mut nan = episode("n", 4, 10, true);
        nan.joint_state[3] = f32::NAN;
        let err = dataset.commit(&nan).unwrap_err();
        assert!(err.to_string().contains("data/joint_state"), "{err}");
        assert_eq!(dataset.episodes(), 1, "refused episodes change nothing");
    }

    #[test]
    fn a_folder_with_other_content_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("notes.txt"), b"mine").unwrap();
        let err = Dataset::open(dir.path()).err().unwrap();
        assert!(err.to_string().contains("not empty"), "{err}");

        let foreign = tempfile::tempdir().unwrap();
        std::fs::write(
            foreign.path().join("zarr.json"),
            br#"{"zarr_format": 3, "node_type": "group", "attributes": {}}"#,
        )
        .unwrap();
        let err = Dataset::open(foreign.path()).err().unwrap();
        assert!(
            err.to_string().contains("not written by the edge recorder"),
            "{err}"
        );
    }
}
