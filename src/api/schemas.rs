//! OpenAPI schemas of the pipeline's types, as the API documents them.
//!
//! The pipeline's `Options` and `Report` are passed through opaquely (deserialised and
//! serialised whole). Until they derive `utoipa::ToSchema`, they are documented here as open
//! objects; when they do, each placeholder becomes one line:
//! `pub use crate::analysis::pipeline::Report as ReportSchema;` (likewise `OptionsSchema`).

use std::borrow::Cow;

use utoipa::openapi::schema::{AdditionalProperties, ObjectBuilder, Type};
use utoipa::openapi::{RefOr, Schema};
use utoipa::{PartialSchema, ToSchema};

/// Schema of the analysis report (the pipeline's `Report`).
pub struct ReportSchema;

impl PartialSchema for ReportSchema {
    fn schema() -> RefOr<Schema> {
        ObjectBuilder::new()
            .schema_type(Type::Object)
            .description(Some(
                "The analysis report: trace summary, preprocessing, identification, \
                 compensation, Allan deviation, timings, software version (one schema shared \
                 by the CLI, the REST API and the dashboard).",
            ))
            .into()
    }
}

impl ToSchema for ReportSchema {
    fn name() -> Cow<'static, str> {
        Cow::Borrowed("Report")
    }
}

/// Schema of the pipeline options (the pipeline's `Options`; `{}` is the paper's settings).
pub struct OptionsSchema;

impl PartialSchema for OptionsSchema {
    fn schema() -> RefOr<Schema> {
        ObjectBuilder::new()
            .schema_type(Type::Object)
            .description(Some(
                "Pipeline options; every field is optional and defaults to the paper's \
                 settings, so {} is valid. Unknown fields are refused.",
            ))
            .additional_properties(Some(AdditionalProperties::FreeForm(false)))
            .into()
    }
}

impl ToSchema for OptionsSchema {
    fn name() -> Cow<'static, str> {
        Cow::Borrowed("Options")
    }
}
