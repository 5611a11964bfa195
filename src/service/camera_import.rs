//! Camera import on the request path: both transports (HTTP `PUT
//! /v1/cameras/{id}` with an `import` body or a raw calibration file, gRPC
//! `ImportCamera`) hand the files here; the stored profile of that id, if
//! any, is the base whose other fields are kept, and the result is stored as
//! `PutCamera` stores profiles (validated, written atomically).

use super::errors::ServiceError;
use super::request::DetectService;
use crate::calibration::{
    import_profile, ExtrinsicsFormat, ImportOptions, IntrinsicsFormat, Source,
};
use crate::geometry::CameraProfile;

/// The calibration files of one import, as text, and their formats (by name;
/// detected from the content when empty).
#[derive(Clone, Debug, Default)]
pub struct CameraImport {
    pub intrinsics: Option<String>,
    pub intrinsics_format: Option<String>,
    pub extrinsics: Option<String>,
    pub extrinsics_format: Option<String>,
    pub options: ImportOptions,
}

/// What an import did: the stored profile, whether it is new, and what was
/// decided on the way (formats detected, direction of the extrinsics).
#[derive(Clone, Debug)]
pub struct ImportOutcome {
    pub profile: CameraProfile,
    pub created: bool,
    pub notes: Vec<String>,
}

fn nonempty(s: &Option<String>) -> Option<&str> {
    s.as_deref().filter(|t| !t.trim().is_empty())
}

fn named<F: std::str::FromStr<Err = crate::Error>>(
    f: &Option<String>,
) -> Result<Option<F>, ServiceError> {
    Ok(f.as_deref()
        .filter(|s| !s.is_empty())
        .map(str::parse)
        .transpose()?)
}

impl DetectService {
    pub async fn import_camera(
        &self,
        id: String,
        req: CameraImport,
    ) -> Result<ImportOutcome, ServiceError> {
        let intrinsics = nonempty(&req.intrinsics)
            .map(|text| -> Result<_, ServiceError> {
                Ok(Source {
                    text,
                    format: named::<IntrinsicsFormat>(&req.intrinsics_format)?,
                })
            })
            .transpose()?;
        let extrinsics = nonempty(&req.extrinsics)
            .map(|text| -> Result<_, ServiceError> {
                Ok(Source {
                    text,
                    format: named::<ExtrinsicsFormat>(&req.extrinsics_format)?,
                })
            })
            .transpose()?;
        if intrinsics.is_none() && extrinsics.is_none() {
            return Err(ServiceError::invalid(
                "an import needs an intrinsics file, an extrinsics file or both",
            ));
        }
        let base = self.cameras().get(&id).ok().map(|p| (*p).clone());
        let (profile, notes) = import_profile(&id, base, intrinsics, extrinsics, &req.options)?;
        let created = self.put_camera(id.clone(), profile).await?;
        let profile = (*self.cameras().get(&id)?).clone();
        Ok(ImportOutcome {
            profile,
            created,
            notes,
        })
    }
}
