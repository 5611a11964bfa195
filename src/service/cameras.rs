//! The camera profiles a running server knows: loaded from a directory at start,
//! edited through the API, and persisted so that an edit survives a restart.
//!
//! The directory is the source of truth on disk and the map the one in memory;
//! writers are serialised so that both always agree. Methods do blocking file I/O:
//! async callers go through `DetectService`, which moves them to the blocking pool.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, RwLock};

use super::errors::ServiceError;
use crate::error::{Error, Result};
use crate::geometry::profile::validate_id;
use crate::geometry::CameraProfile;

struct Entry {
    profile: Arc<CameraProfile>,
    /// The file it came from: not always `<id>.toml` for hand-written profiles.
    path: PathBuf,
}

pub struct CameraRegistry {
    dir: PathBuf,
    profiles: RwLock<BTreeMap<String, Entry>>,
    writer: Mutex<()>,
    read_only: bool,
}

/// What a [`CameraRegistry::reload`] changed.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct ReloadReport {
    pub added: Vec<String>,
    pub changed: Vec<String>,
    pub removed: Vec<String>,
    /// One line per file that was refused (its previous profile, if any, kept).
    pub refused: Vec<String>,
}

impl ReloadReport {
    pub fn changed_anything(&self) -> bool {
        !(self.added.is_empty() && self.changed.is_empty() && self.removed.is_empty())
    }
}

impl CameraRegistry {
    /// Every `*.toml` profile in `dir` (created if absent); any invalid file or
    /// duplicate id refuses the start with a message naming the file.
    pub fn load(dir: impl Into<PathBuf>) -> Result<CameraRegistry> {
        Self::load_with(dir, false)
    }

    /// As [`Self::load`]; `read_only` refuses every put and delete.
    pub fn load_with(dir: impl Into<PathBuf>, read_only: bool) -> Result<CameraRegistry> {
        let dir = dir.into();
        if !read_only {
            std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
            sweep_stale_temp_files(&dir);
        }
        let paths = CameraProfile::files_in(&dir)?;
        let mut profiles = BTreeMap::new();
        for path in paths {
            let p = CameraProfile::load(&path)?;
            if let Some(other) = profiles.get(&p.id).map(|e: &Entry| e.path.clone()) {
                return Err(Error::Config(format!(
                    "duplicate camera profile id {:?} in {} and {}",
                    p.id,
                    other.display(),
                    path.display()
                )));
            }
            profiles.insert(
                p.id.clone(),
                Entry {
                    profile: Arc::new(p),
                    path,
                },
            );
        }
        Ok(CameraRegistry {
            dir,
            profiles: RwLock::new(profiles),
            writer: Mutex::new(()),
            read_only,
        })
    }

    pub fn read_only(&self) -> bool {
        self.read_only
    }

    fn check_writable(&self) -> Result<(), ServiceError> {
        if self.read_only {
            return Err(ServiceError::FailedPrecondition(format!(
                "camera profiles are read-only on this server (cameras.read_only): they come \
                 from {}, which every replica watches; change the profile there (e.g. the \
                 ConfigMap that `graspd camera import` produced)",
                self.dir.display()
            )));
        }
        Ok(())
    }

    /// Re-reads the directory, so that files changed outside the server are
    /// served: new and changed files replace what was loaded, removed files'
    /// profiles go. A file that fails to parse or validate, or repeats another
    /// file's id, is refused, and the profile it held before (if any) stays.
    /// Serialised with puts and deletes.
    pub fn reload(&self) -> ReloadReport {
        let _w = self.write_lock();
        let mut report = ReloadReport::default();
        let paths = match CameraProfile::files_in(&self.dir) {
            Ok(p) => p,
            Err(e) => {
                // An unreadable directory (a volume being remounted) changes nothing.
                report.refused.push(e.to_string());
                return report;
            }
        };
        let mut next: BTreeMap<String, Entry> = BTreeMap::new();
        {
            let current = self.read();
            for path in paths {
                match CameraProfile::load(&path) {
                    Ok(p) if next.contains_key(&p.id) => report.refused.push(format!(
                        "{}: camera id {:?} is already defined by {}",
                        path.display(),
                        p.id,
                        next[&p.id].path.display()
                    )),
                    Ok(p) => {
                        let entry = Entry {
                            profile: Arc::new(p),
                            path,
                        };
                        next.insert(entry.profile.id.clone(), entry);
                    }
                    Err(e) => {
                        report.refused.push(e.to_string());
                        let kept = current.iter().find(|(_, e)| e.path == path);
                        if let Some((id, old)) = kept.filter(|(id, _)| !next.contains_key(*id)) {
                            let entry = Entry {
                                profile: Arc::clone(&old.profile),
                                path,
                            };
                            next.insert(id.clone(), entry);
                        }
                    }
                }
            }
            for (id, e) in next.iter() {
                match current.get(id) {
                    None => report.added.push(id.clone()),
                    Some(old) if old.profile != e.profile => report.changed.push(id.clone()),
                    Some(_) => {}
                }
            }
            report.removed = current
                .keys()
                .filter(|id| !next.contains_key(*id))
                .cloned()
                .collect();
        }
        if report.changed_anything() {
            *self.write() = next;
        }
        report
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn get(&self, id: &str) -> Result<Arc<CameraProfile>, ServiceError> {
        self.read()
            .get(id)
            .map(|e| Arc::clone(&e.profile))
            .ok_or_else(|| ServiceError::not_found(format!("unknown camera {id:?}")))
    }

    /// Sorted by id.
    pub fn list(&self) -> Vec<Arc<CameraProfile>> {
        self.read()
            .values()
            .map(|e| Arc::clone(&e.profile))
            .collect()
    }

    pub fn len(&self) -> usize {
        self.read().len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Creates or replaces the profile `id`; returns whether it was new. The
    /// profile is validated before anything is written, and written atomically
    /// before it is used, so a refused or crashed put changes nothing.
    pub fn put(&self, id: &str, profile: CameraProfile) -> Result<bool, ServiceError> {
        self.check_writable()?;
        validate_id(id).map_err(|e| ServiceError::invalid(e.to_string()))?;
        if profile.id != id {
            return Err(ServiceError::invalid(format!(
                "the profile's id {:?} differs from the camera id {id:?} it is put as",
                profile.id
            )));
        }
        profile
            .validate()
            .map_err(|e| ServiceError::invalid(e.to_string()))?;
        let _w = self.write_lock();
        let path = profile.save_atomic(&self.dir)?;
        let old = self.write().insert(
            id.to_string(),
            Entry {
                profile: Arc::new(profile),
                path: path.clone(),
            },
        );
        if let Some(old) = &old {
            // A hand-named file would otherwise load as a duplicate id next start.
            if old.path != path {
                remove_file(&old.path)?;
            }
        }
        Ok(old.is_none())
    }

    pub fn delete(&self, id: &str) -> Result<(), ServiceError> {
        self.check_writable()?;
        let _w = self.write_lock();
        let path = match self.read().get(id) {
            Some(e) => e.path.clone(),
            None => return Err(ServiceError::not_found(format!("unknown camera {id:?}"))),
        };
        // File first: if it cannot be removed the profile stays, on disk and here.
        remove_file(&path)?;
        self.write().remove(id);
        Ok(())
    }

    fn read(&self) -> std::sync::RwLockReadGuard<'_, BTreeMap<String, Entry>> {
        self.profiles.read().unwrap_or_else(|p| p.into_inner())
    }

    fn write(&self) -> std::sync::RwLockWriteGuard<'_, BTreeMap<String, Entry>> {
        self.profiles.write().unwrap_or_else(|p| p.into_inner())
    }

    fn write_lock(&self) -> std::sync::MutexGuard<'_, ()> {
        self.writer.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// A save's temporary file outlives it only when the process died mid-write
/// (kill -9, power loss). Saves take milliseconds, so one older than this is
/// stale even when another process shares the directory.
const STALE_TEMP_AGE: std::time::Duration = std::time::Duration::from_secs(60);

/// Removes stale `.ID.toml.tmp.PID.N` files (never loaded, but they pile up).
fn sweep_stale_temp_files(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name();
        let name = name.to_string_lossy();
        if !(name.starts_with('.') && name.contains(".toml.tmp.")) {
            continue;
        }
        let age = e
            .metadata()
            .and_then(|m| m.modified())
            .ok()
            .and_then(|t| t.elapsed().ok());
        if age.is_some_and(|a| a > STALE_TEMP_AGE) && std::fs::remove_file(e.path()).is_ok() {
            tracing::info!(file = %e.path().display(), "removed a stale temporary profile file");
        }
    }
}

fn remove_file(path: &Path) -> Result<(), ServiceError> {
    match std::fs::remove_file(path) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(Error::io(path, e).into()),
    }
    if let Some(dir) = path.parent() {
        // Make the removal durable like the atomic save makes a write durable.
        if let Ok(d) = std::fs::File::open(dir) {
            let _ = d.sync_all();
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("graspd-cameras-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn example(id: &str) -> CameraProfile {
        let text = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("config/cameras/realsense-d435.toml"),
        )
        .unwrap();
        let mut p = CameraProfile::from_toml_str(&text).unwrap();
        p.id = id.to_string();
        p
    }

    #[test]
    fn stale_temp_files_of_killed_saves_are_swept_at_load() {
        let dir = temp_dir("sweep");
        example("cam-a").save_atomic(&dir).unwrap();
        let old = dir.join(".cam-a.toml.tmp.4242.0");
        let fresh = dir.join(".cam-a.toml.tmp.4243.0");
        for p in [&old, &fresh] {
            std::fs::write(p, "half a profile").unwrap();
        }
        let past = std::time::SystemTime::now() - std::time::Duration::from_secs(3600);
        std::fs::File::options()
            .write(true)
            .open(&old)
            .unwrap()
            .set_modified(past)
            .unwrap();
        let reg = CameraRegistry::load(&dir).unwrap();
        assert_eq!(reg.len(), 1);
        assert!(!old.exists(), "an hour-old temp file is a killed save's");
        assert!(
            fresh.exists(),
            "a fresh one may be another process's save in progress"
        );
    }

    #[test]
    fn crud_survives_restart() {
        let dir = temp_dir("crud");
        let reg = CameraRegistry::load(&dir).unwrap();
        assert!(reg.is_empty());
        assert!(reg.put("cam-a", example("cam-a")).unwrap());
        assert!(reg.put("cam-b", example("cam-b")).unwrap());
        let mut changed = example("cam-a");
        changed.depth_scale = 0.0005;
        assert!(!reg.put("cam-a", changed).unwrap());
        reg.delete("cam-b").unwrap();
        assert!(matches!(
            reg.delete("cam-b"),
            Err(ServiceError::NotFound(_))
        ));

        let again = CameraRegistry::load(&dir).unwrap();
        let ids: Vec<String> = again.list().iter().map(|p| p.id.clone()).collect();
        assert_eq!(ids, ["cam-a"]);
        assert_eq!(again.get("cam-a").unwrap().depth_scale, 0.0005);
        assert!(matches!(again.get("cam-b"), Err(ServiceError::NotFound(_))));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn invalid_calibration_is_refused_and_not_written() {
        let dir = temp_dir("invalid");
        let reg = CameraRegistry::load(&dir).unwrap();
        reg.put("cam", example("cam")).unwrap();
        let before = std::fs::read_to_string(dir.join("cam.toml")).unwrap();

        let mut bad_focal = example("cam");
        bad_focal.intrinsics.fx = -1.0;
        let mut bad_rotation = example("cam");
        bad_rotation.extrinsics = crate::geometry::Extrinsics {
            translation: None,
            rotation_xyzw: None,
            matrix: Some([
                [2.0, 0.0, 0.0, 0.0],
                [0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, 1.0, 0.0],
                [0.0, 0.0, 0.0, 1.0],
            ]),
        };
        let mut bad_scale = example("new-cam");
        bad_scale.depth_scale = 0.0;
        for (id, p) in [
            ("cam", bad_focal),
            ("cam", bad_rotation),
            ("new-cam", bad_scale),
        ] {
            let e = reg.put(id, p).unwrap_err();
            assert!(matches!(e, ServiceError::InvalidInput(_)), "{e:?}");
        }
        assert!(matches!(
            reg.put("other", example("cam")),
            Err(ServiceError::InvalidInput(_))
        ));
        assert!(matches!(
            reg.put("../evil", example("../evil")),
            Err(ServiceError::InvalidInput(_))
        ));

        assert_eq!(
            std::fs::read_to_string(dir.join("cam.toml")).unwrap(),
            before
        );
        let mut files: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        files.sort();
        assert_eq!(files, ["cam.toml"]);
        let again = CameraRegistry::load(&dir).unwrap();
        assert_eq!(again.len(), 1);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn reload_serves_outside_edits_and_keeps_the_last_good_profile() {
        let dir = temp_dir("reload");
        example("cam-a").save_atomic(&dir).unwrap();
        let reg = CameraRegistry::load_with(&dir, true).unwrap();
        assert_eq!(reg.reload(), ReloadReport::default(), "nothing changed");
        // A new file, and an edited one.
        example("cam-b").save_atomic(&dir).unwrap();
        let mut a = example("cam-a");
        a.intrinsics.fx = 600.0;
        a.save_atomic(&dir).unwrap();
        let r = reg.reload();
        assert_eq!(
            (r.added, r.changed),
            (vec!["cam-b".to_string()], vec!["cam-a".to_string()])
        );
        assert_eq!(reg.get("cam-a").unwrap().intrinsics.fx, 600.0);
        // A broken edit is refused; the profile that file held stays.
        std::fs::write(dir.join("cam-a.toml"), "id = \"cam-a\"\nwidth = -3\n").unwrap();
        let r = reg.reload();
        assert!(!r.changed_anything(), "{r:?}");
        assert!(r.refused[0].contains("cam-a.toml"), "{r:?}");
        assert_eq!(reg.get("cam-a").unwrap().intrinsics.fx, 600.0);
        // A second file claiming an id is refused; a removed file's profile goes.
        let mut dup = example("cam-b");
        dup.description = Some("a copy".into());
        std::fs::write(dir.join("zz-copy.toml"), dup.to_toml_string().unwrap()).unwrap();
        std::fs::remove_file(dir.join("cam-a.toml")).unwrap();
        let r = reg.reload();
        assert_eq!(r.removed, ["cam-a"]);
        assert!(
            r.refused.iter().any(|m| m.contains("already defined")),
            "{r:?}"
        );
        assert_eq!(
            reg.get("cam-b").unwrap().description,
            example("cam-b").description
        );
    }

    #[test]
    fn a_read_only_registry_refuses_writes_and_says_where_profiles_come_from() {
        let dir = temp_dir("read-only");
        example("cam-a").save_atomic(&dir).unwrap();
        let reg = CameraRegistry::load_with(&dir, true).unwrap();
        for e in [
            reg.put("cam-b", example("cam-b")).unwrap_err(),
            reg.delete("cam-a").unwrap_err(),
        ] {
            assert!(matches!(e, ServiceError::FailedPrecondition(_)), "{e:?}");
            assert!(e.to_string().contains(dir.to_str().unwrap()), "{e}");
        }
        assert_eq!(reg.len(), 1);
        assert!(!dir.join("cam-b.toml").exists());
    }
}
