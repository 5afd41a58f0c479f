//! The operator API: JSON over HTTP under `/api/v1/`, each session's routes authorised by that
//! session's operator token (`Authorization: Bearer ...`). Its OpenAPI document is generated
//! from the handlers below (utoipa) and served at `/api/v1/openapi.json`.
//!
//! Every refusal is a 4xx with a JSON body `{"error": {"code", "message"}}` and changes nothing.

use std::sync::Arc;
use std::time::Duration;

use axum::Json;
use axum::body::Bytes;
use axum::extract::rejection::{BytesRejection, JsonRejection, QueryRejection};
use axum::extract::{DefaultBodyLimit, Path, Query, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use utoipa::{OpenApi, ToSchema};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use crate::config::constant_time_eq;
use crate::frame_slot::UserId;
use crate::state::ServerState;
use crate::store::{SharedState, Show, Vehicle};
use crate::tokens::{DEFAULT_TTL, MAX_TTL};
use crate::world::{EditError, Edited, Exported, World, not_a_flashlight};
use mrdome_model::scene::PhantomSpec;
use mrdome_protocol::LightSpec;

/// The largest request body the API reads.
pub const MAX_BODY_BYTES: usize = 64 * 1024;

/// The API's routes, ready to merge into the server's router.
pub fn router(state: Arc<ServerState>) -> axum::Router {
    let (router, _) = api().split_for_parts();
    router
        .layer(DefaultBodyLimit::max(MAX_BODY_BYTES))
        .with_state(state)
}

/// The OpenAPI document of every route in [`router`].
pub fn openapi() -> utoipa::openapi::OpenApi {
    api().split_for_parts().1
}

#[derive(OpenApi)]
#[openapi(
    info(
        title = "mrdome operator API",
        description = "Dome sessions, their users and their shared state. Each session's routes \
                       take that session's operator token as a bearer token."
    ),
    components(schemas(ApiError, ErrorBody)),
    modifiers(&OperatorToken)
)]
struct ApiDoc;

/// The bearer scheme every session route names as `operator_token`.
struct OperatorToken;

impl utoipa::Modify for OperatorToken {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
        let scheme = HttpBuilder::new()
            .scheme(HttpAuthScheme::Bearer)
            .description(Some(
                "the session's `operator_token` from the server's configuration",
            ))
            .build();
        openapi
            .components
            .get_or_insert_with(Default::default)
            .add_security_scheme("operator_token", SecurityScheme::Http(scheme));
    }
}

fn api() -> OpenApiRouter<Arc<ServerState>> {
    OpenApiRouter::with_openapi(ApiDoc::openapi())
        .routes(routes!(list_sessions))
        .routes(routes!(list_users))
        .routes(routes!(remove_user))
        .routes(routes!(get_lights))
        .routes(routes!(set_light, remove_light))
        .routes(routes!(export_state, import_state))
        .routes(routes!(get_scene, switch_scene))
        .routes(routes!(get_phantoms))
        .routes(routes!(set_phantom, remove_phantom))
        .routes(routes!(get_show, set_show))
        .routes(routes!(get_vehicle, set_vehicle))
        .routes(routes!(mint_token))
        .routes(routes!(openapi_json))
}

/// What went wrong, for people and for programs.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct ErrorBody {
    /// Stable: `unauthorized`, `unknown_session`, `unknown_user`, `bad_request`,
    /// `invalid`, `conflict`, `payload_too_large`, `starting`, `not_saved`.
    pub code: &'static str,
    /// For people; not stable.
    pub message: String,
    /// `conflict`: the session's revision now, to edit on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub current_revision: Option<u64>,
}

/// A refused request: its status and the JSON body `{"error": ...}`.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct ApiError {
    #[serde(skip)]
    status: StatusCode,
    pub error: ErrorBody,
}

impl ApiError {
    fn new(status: StatusCode, code: &'static str, message: impl Into<String>) -> Self {
        Self {
            status,
            error: ErrorBody {
                code,
                message: message.into(),
                current_revision: None,
            },
        }
    }

    fn unauthorized() -> Self {
        Self::new(
            StatusCode::UNAUTHORIZED,
            "unauthorized",
            "give the session's operator token as `Authorization: Bearer TOKEN`",
        )
    }

    /// An edit that was not made.
    fn from_edit(err: &EditError) -> Self {
        match err {
            EditError::Refused(reason) => Self::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                "invalid",
                format!("nothing changed: {reason}"),
            ),
            EditError::Conflict { current, .. } => {
                let mut error = Self::new(StatusCode::CONFLICT, "conflict", err.to_string());
                error.error.current_revision = Some(*current);
                error
            }
            EditError::NotSaved => Self::new(
                StatusCode::INTERNAL_SERVER_ERROR,
                "not_saved",
                "the change could not be saved and was undone",
            ),
            EditError::Retired => {
                Self::new(StatusCode::NOT_FOUND, "unknown_session", err.to_string())
            }
            EditError::Failed(_) => Self::new(
                StatusCode::INTERNAL_SERVER_ERROR,
                "internal",
                err.to_string(),
            ),
        }
    }

    /// A JSON body axum could not read (malformed, wrong fields, too large).
    fn from_rejection(rejection: &JsonRejection) -> Self {
        Self::from_status(rejection.status(), rejection.body_text())
    }

    /// A body axum refused with `status` (too large, unreadable).
    fn from_status(status: StatusCode, message: String) -> Self {
        let code = match status {
            StatusCode::PAYLOAD_TOO_LARGE => "payload_too_large",
            // JSON of the wrong shape (a string for a number, a missing field).
            StatusCode::UNPROCESSABLE_ENTITY => "invalid",
            _ => "bad_request",
        };
        Self::new(status, code, message)
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let mut response = (self.status, Json(&self)).into_response();
        if self.status == StatusCode::UNAUTHORIZED {
            response.headers_mut().insert(
                header::WWW_AUTHENTICATE,
                header::HeaderValue::from_static("Bearer"),
            );
        }
        response
    }
}

/// The bearer token of a request, if it has one.
fn bearer(headers: &HeaderMap) -> Option<&str> {
    headers
        .get(header::AUTHORIZATION)?
        .to_str()
        .ok()?
        .strip_prefix("Bearer ")
        .map(str::trim)
}

/// Whether `headers` carry the operator token of `world`'s session, as its configuration has
/// it now.
fn operates(headers: &HeaderMap, world: &World) -> bool {
    let Some(given) = bearer(headers) else {
        return false;
    };
    world
        .config()
        .operator_token
        .as_ref()
        .is_some_and(|t| constant_time_eq(t.as_bytes(), given.as_bytes()))
}

/// The world of session `name`, when the request carries its operator token. An unknown
/// session and a wrong token are told apart only to a caller who operates some session.
fn authorised(
    state: &ServerState,
    headers: &HeaderMap,
    name: &str,
) -> Result<Arc<World>, ApiError> {
    let worlds = state.worlds();
    let world = worlds.iter().find(|w| w.name == name);
    if let Some(world) = world
        && operates(headers, world)
    {
        return Ok(Arc::clone(world));
    }
    let operates_any = worlds.iter().any(|w| operates(headers, w));
    if operates_any && world.is_none() {
        return Err(ApiError::new(
            StatusCode::NOT_FOUND,
            "unknown_session",
            format!("no dome session named {name:?}"),
        ));
    }
    Err(ApiError::unauthorized())
}

/// A dome session.
#[derive(Debug, Serialize, ToSchema)]
pub struct SessionSummary {
    pub name: String,
    /// The scene it serves, by its name among `scenes`.
    pub scene: String,
    /// The scenes its operator may switch to.
    pub scenes: Vec<String>,
    /// `running` or `stopped`.
    #[schema(value_type = String)]
    pub show: Show,
    /// Users connected now.
    pub users: usize,
}

/// Lists the sessions the bearer token operates.
#[utoipa::path(
    get,
    path = "/api/v1/sessions",
    responses(
        (status = 200, description = "The sessions this token operates", body = [SessionSummary]),
        (status = 401, description = "No session has this operator token", body = ApiError),
    ),
    security(("operator_token" = []))
)]
async fn list_sessions(
    State(state): State<Arc<ServerState>>,
    headers: HeaderMap,
) -> Result<Json<Vec<SessionSummary>>, ApiError> {
    let sessions: Vec<SessionSummary> = state
        .worlds()
        .iter()
        .filter(|w| operates(&headers, w))
        .map(|w| SessionSummary {
            name: w.name.clone(),
            scene: w.stage().scene_name.clone(),
            scenes: w.scene_names(),
            show: w.show().show,
            users: w.user_list().len(),
        })
        .collect();
    if sessions.is_empty() {
        return Err(ApiError::unauthorized());
    }
    Ok(Json(sessions))
}

/// A connected user.
#[derive(Debug, Serialize, ToSchema)]
pub struct UserSummary {
    pub id: UserId,
    pub name: String,
    /// `visitor`, `operator`, `display` or `capture`.
    pub role: String,
    /// `#rrggbb`.
    pub key_color: String,
    /// Rendered frames sent per second, lately.
    pub fps: f64,
    /// Milliseconds from a camera frame's arrival to its rendered frame's send, lately.
    pub latency_ms: f64,
    /// Rendered frames sent in all.
    pub frames: u64,
    /// The fraction of their latest camera frame the chroma key could not tell from their
    /// cloth by colour (clothes that match their light, which the key loses); null until
    /// measured, and for users whose key learns nothing.
    pub ambiguous: Option<f64>,
}

/// Lists a session's connected users.
#[utoipa::path(
    get,
    path = "/api/v1/sessions/{session}/users",
    params(("session" = String, Path, description = "The session's name")),
    responses(
        (status = 200, description = "The session's users, by id", body = [UserSummary]),
        (status = 401, description = "Not this session's operator token", body = ApiError),
        (status = 404, description = "No such session", body = ApiError),
    ),
    security(("operator_token" = []))
)]
async fn list_users(
    State(state): State<Arc<ServerState>>,
    headers: HeaderMap,
    Path(session): Path<String>,
) -> Result<Json<Vec<UserSummary>>, ApiError> {
    let world = authorised(&state, &headers, &session)?;
    let now = state.clock.now();
    let users = world
        .user_list()
        .into_iter()
        .map(|(id, u)| UserSummary {
            id,
            name: u.name,
            role: u.role.to_string(),
            key_color: u.key_color.to_string(),
            fps: u.stats.fps_at(now),
            latency_ms: u.stats.latency_ms,
            frames: u.stats.frames,
            ambiguous: u.stats.ambiguous,
        })
        .collect();
    Ok(Json(users))
}

/// Removes a user: they are told `removed`, and their connection closes with 4403.
#[utoipa::path(
    delete,
    path = "/api/v1/sessions/{session}/users/{id}",
    params(
        ("session" = String, Path, description = "The session's name"),
        ("id" = u64, Path, description = "The user's id"),
    ),
    responses(
        (status = 204, description = "The user is being removed"),
        (status = 401, description = "Not this session's operator token", body = ApiError),
        (status = 404, description = "No such session or user", body = ApiError),
    ),
    security(("operator_token" = []))
)]
async fn remove_user(
    State(state): State<Arc<ServerState>>,
    headers: HeaderMap,
    Path((session, id)): Path<(String, UserId)>,
) -> Result<StatusCode, ApiError> {
    let world = authorised(&state, &headers, &session)?;
    if world.kick(id) {
        tracing::info!(session, user = id, "removed by the operator");
        Ok(StatusCode::NO_CONTENT)
    } else {
        Err(ApiError::new(
            StatusCode::NOT_FOUND,
            "unknown_user",
            format!("no user {id} in session {session:?}"),
        ))
    }
}

/// The session's shared lights.
#[derive(Debug, Serialize, ToSchema)]
pub struct Lights {
    /// The revision of the session's shared state (0: never edited); an edit may name it as
    /// its `base_revision`.
    pub revision: u64,
    /// Every light users may control, as in the protocol's `lights` message.
    #[schema(value_type = Vec<Object>)]
    pub lights: Vec<LightSpec>,
}

impl From<Edited> for Lights {
    fn from(edited: Edited) -> Self {
        Self {
            revision: edited.revision,
            lights: edited.lights,
        }
    }
}

/// Reads the session's lights.
#[utoipa::path(
    get,
    path = "/api/v1/sessions/{session}/lights",
    params(("session" = String, Path, description = "The session's name")),
    responses(
        (status = 200, description = "The lights now", body = Lights),
        (status = 401, description = "Not this session's operator token", body = ApiError),
        (status = 404, description = "No such session", body = ApiError),
    ),
    security(("operator_token" = []))
)]
async fn get_lights(
    State(state): State<Arc<ServerState>>,
    headers: HeaderMap,
    Path(session): Path<String>,
) -> Result<Json<Lights>, ApiError> {
    let world = authorised(&state, &headers, &session)?;
    Ok(Json(Lights {
        revision: world.revision(),
        lights: world.lights.current(),
    }))
}

/// A light to add or replace.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct LightEdit {
    /// As in the protocol's `set_light`; its `id` must be the path's.
    #[schema(value_type = Object)]
    pub light: LightSpec,
    /// The revision this edit was made on; refused with `conflict` if the session has moved on.
    pub base_revision: Option<u64>,
}

/// A body read as JSON, or the refusal.
fn body<T>(body: Result<Json<T>, JsonRejection>) -> Result<T, ApiError> {
    body.map(|Json(t)| t)
        .map_err(|rejection| ApiError::from_rejection(&rejection))
}

fn no_flashlight(id: &str) -> Result<(), ApiError> {
    not_a_flashlight(id)
        .map_err(|reason| ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, "invalid", reason))
}

/// An operator's light, checked as the protocol's parse checks a `set_light`'s, and not a
/// user's flashlight.
fn check_light(light: &LightSpec) -> Result<(), ApiError> {
    no_flashlight(light.id())?;
    light
        .validate()
        .map_err(|err| ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, "invalid", err.to_string()))
}

/// Adds the light, or replaces the one with its id; durable when answered.
#[utoipa::path(
    put,
    path = "/api/v1/sessions/{session}/lights/{id}",
    params(
        ("session" = String, Path, description = "The session's name"),
        ("id" = String, Path, description = "The light's id"),
    ),
    request_body = LightEdit,
    responses(
        (status = 200, description = "Every light now, and the new revision", body = Lights),
        (status = 400, description = "Not a light, or the path's id is not the light's", body = ApiError),
        (status = 401, description = "Not this session's operator token", body = ApiError),
        (status = 404, description = "No such session", body = ApiError),
        (status = 409, description = "The base revision is stale", body = ApiError),
        (status = 413, description = "Over 64 KiB", body = ApiError),
        (status = 422, description = "The light is invalid or past the scene's limits", body = ApiError),
    ),
    security(("operator_token" = []))
)]
async fn set_light(
    State(state): State<Arc<ServerState>>,
    headers: HeaderMap,
    Path((session, id)): Path<(String, String)>,
    edit: Result<Json<LightEdit>, JsonRejection>,
) -> Result<Json<Lights>, ApiError> {
    let world = authorised(&state, &headers, &session)?;
    let edit = body(edit)?;
    if edit.light.id() != id {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            "bad_request",
            format!(
                "the path names light {id:?}, the body {:?}",
                edit.light.id()
            ),
        ));
    }
    check_light(&edit.light)?;
    let store = state.store().cloned();
    let light = edit.light;
    let edited = world
        .edit_lights(store, edit.base_revision, |lights| lights.set(light))
        .await
        .map_err(|err| ApiError::from_edit(&err))?;
    tracing::info!(
        session,
        light = id,
        revision = edited.revision,
        "light set through the API"
    );
    Ok(Json(edited.into()))
}

/// Where an edit is made.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
pub struct Revision {
    /// The revision this edit was made on; refused with `conflict` if the session has moved on.
    pub base_revision: Option<u64>,
}

/// Removes the light; durable when answered.
#[utoipa::path(
    delete,
    path = "/api/v1/sessions/{session}/lights/{id}",
    params(
        ("session" = String, Path, description = "The session's name"),
        ("id" = String, Path, description = "The light's id"),
        Revision,
    ),
    responses(
        (status = 200, description = "Every light now, and the new revision", body = Lights),
        (status = 401, description = "Not this session's operator token", body = ApiError),
        (status = 404, description = "No such session", body = ApiError),
        (status = 409, description = "The base revision is stale", body = ApiError),
        (status = 422, description = "No such light", body = ApiError),
    ),
    security(("operator_token" = []))
)]
async fn remove_light(
    State(state): State<Arc<ServerState>>,
    headers: HeaderMap,
    Path((session, id)): Path<(String, String)>,
    revision: Result<Query<Revision>, QueryRejection>,
) -> Result<Json<Lights>, ApiError> {
    let world = authorised(&state, &headers, &session)?;
    let Query(revision) = revision
        .map_err(|rejection| ApiError::from_status(rejection.status(), rejection.body_text()))?;
    no_flashlight(&id)?;
    let store = state.store().cloned();
    let edited = world
        .edit_lights(store, revision.base_revision, {
            let id = id.clone();
            move |lights| lights.remove(&id)
        })
        .await
        .map_err(|err| ApiError::from_edit(&err))?;
    tracing::info!(
        session,
        light = id,
        revision = edited.revision,
        "light removed through the API"
    );
    Ok(Json(edited.into()))
}

/// A session's shared state: what a restart restores, and what an import sets. A field left
/// out of an import takes its default: the session's first scene, the scene's own phantoms,
/// the show running, the vehicle at its start.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SessionState {
    /// The revision it is at (export); the revision it was made on (import, optional).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub revision: Option<u64>,
    /// The scene, by its name among the session's scenes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene: Option<String>,
    /// The operator's lights (every controllable light but users' flashlights).
    #[schema(value_type = Vec<Object>)]
    pub lights: Vec<LightSpec>,
    /// The phantoms, once edited (left out: the scene's own), as a scene file gives them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Vec<Object>>)]
    pub phantoms: Option<Vec<PhantomSpec>>,
    /// `running` (left out) or `stopped`.
    #[serde(default, skip_serializing_if = "Show::is_running")]
    #[schema(value_type = String)]
    pub show: Show,
    /// `{"position": [x, y, z]}`, world metres from its start (left out: at its start).
    #[serde(default, skip_serializing_if = "Vehicle::is_at_start")]
    #[schema(value_type = Object)]
    pub vehicle: Vehicle,
}

impl From<Exported> for SessionState {
    fn from(exported: Exported) -> Self {
        let SharedState {
            scene,
            lights,
            phantoms,
            show,
            vehicle,
        } = exported.state;
        Self {
            revision: Some(exported.revision),
            scene,
            lights,
            phantoms,
            show,
            vehicle,
        }
    }
}

/// An internal error, as the API reports it.
fn internal(err: impl std::fmt::Display) -> ApiError {
    ApiError::new(
        StatusCode::INTERNAL_SERVER_ERROR,
        "internal",
        err.to_string(),
    )
}

/// Exports the session's shared state as JSON; equal states give the same bytes.
#[utoipa::path(
    get,
    path = "/api/v1/sessions/{session}/state",
    params(("session" = String, Path, description = "The session's name")),
    responses(
        (status = 200, description = "The state and its revision", body = SessionState),
        (status = 401, description = "Not this session's operator token", body = ApiError),
        (status = 404, description = "No such session", body = ApiError),
    ),
    security(("operator_token" = []))
)]
async fn export_state(
    State(state): State<Arc<ServerState>>,
    headers: HeaderMap,
    Path(session): Path<String>,
) -> Result<Response, ApiError> {
    let world = authorised(&state, &headers, &session)?;
    // Under the edit guard, the state and the revision are one moment's.
    let exported = SessionState::from(world.exported().await);
    let body = serde_json::to_string(&exported).map_err(internal)?;
    Ok(([(header::CONTENT_TYPE, "application/json")], body).into_response())
}

/// Imports a session's shared state: its scene, phantoms and show, and its lights in place of
/// the operator's (users' flashlights stay where they fit); durable when answered.
#[utoipa::path(
    put,
    path = "/api/v1/sessions/{session}/state",
    params(("session" = String, Path, description = "The session's name")),
    request_body = SessionState,
    responses(
        (status = 200, description = "The state now, and its revision", body = SessionState),
        (status = 400, description = "Not a state", body = ApiError),
        (status = 401, description = "Not this session's operator token", body = ApiError),
        (status = 404, description = "No such session", body = ApiError),
        (status = 409, description = "The state's revision is stale", body = ApiError),
        (status = 413, description = "Over 64 KiB", body = ApiError),
        (status = 422, description = "An unknown scene, an invalid light or phantom, or past the scene's limits", body = ApiError),
    ),
    security(("operator_token" = []))
)]
async fn import_state(
    State(state): State<Arc<ServerState>>,
    headers: HeaderMap,
    Path(session): Path<String>,
    imported: Result<Json<SessionState>, JsonRejection>,
) -> Result<Json<SessionState>, ApiError> {
    let world = authorised(&state, &headers, &session)?;
    let imported = body(imported)?;
    for light in &imported.lights {
        check_light(light)?;
    }
    check_vehicle(&imported.vehicle)?;
    let wanted = SharedState {
        scene: imported.scene,
        lights: imported.lights,
        phantoms: imported.phantoms,
        show: imported.show,
        vehicle: imported.vehicle,
    };
    let edited = edit_state(&state, &world, imported.revision, move |_| Ok(wanted)).await?;
    tracing::info!(
        session,
        revision = edited.revision,
        "state imported through the API"
    );
    Ok(Json(edited.into()))
}

/// Makes an edit of `world`'s whole state through [`World::edit_state`], durable when it
/// returns.
async fn edit_state(
    state: &ServerState,
    world: &Arc<World>,
    base_revision: Option<u64>,
    next: impl FnOnce(SharedState) -> Result<SharedState, String> + Send + 'static,
) -> Result<Exported, ApiError> {
    world
        .edit_state(
            state.store().cloned(),
            base_revision,
            state.clock.now(),
            next,
        )
        .await
        .map_err(|err| ApiError::from_edit(&err))
}

/// The scene a session serves, and the ones it may switch to.
#[derive(Debug, Serialize, ToSchema)]
pub struct SceneNow {
    /// The revision of the session's shared state.
    pub revision: u64,
    pub scene: String,
    pub scenes: Vec<String>,
}

impl SceneNow {
    fn of(world: &World, exported: &Exported) -> Self {
        Self {
            revision: exported.revision,
            scene: exported.stage.scene_name.clone(),
            scenes: world.scene_names(),
        }
    }
}

/// Reads the session's scene.
#[utoipa::path(
    get,
    path = "/api/v1/sessions/{session}/scene",
    params(("session" = String, Path, description = "The session's name")),
    responses(
        (status = 200, description = "The scene now, and the session's scenes", body = SceneNow),
        (status = 401, description = "Not this session's operator token", body = ApiError),
        (status = 404, description = "No such session", body = ApiError),
    ),
    security(("operator_token" = []))
)]
async fn get_scene(
    State(state): State<Arc<ServerState>>,
    headers: HeaderMap,
    Path(session): Path<String>,
) -> Result<Json<SceneNow>, ApiError> {
    let world = authorised(&state, &headers, &session)?;
    let exported = world.exported().await;
    Ok(Json(SceneNow::of(&world, &exported)))
}

/// A scene to switch to.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SceneSwitch {
    /// One of the session's scenes, by name.
    pub scene: String,
    /// The revision this edit was made on; refused with `conflict` if the session has moved on.
    pub base_revision: Option<u64>,
}

/// Switches the session to another of its scenes: the lights and phantoms become the new
/// scene's own (users' flashlights stay where they fit); every user sees it from their next
/// frame. Durable when answered.
#[utoipa::path(
    put,
    path = "/api/v1/sessions/{session}/scene",
    params(("session" = String, Path, description = "The session's name")),
    request_body = SceneSwitch,
    responses(
        (status = 200, description = "The scene now, and the new revision", body = SceneNow),
        (status = 400, description = "Not a switch", body = ApiError),
        (status = 401, description = "Not this session's operator token", body = ApiError),
        (status = 404, description = "No such session", body = ApiError),
        (status = 409, description = "The base revision is stale", body = ApiError),
        (status = 422, description = "The session has no such scene", body = ApiError),
    ),
    security(("operator_token" = []))
)]
async fn switch_scene(
    State(state): State<Arc<ServerState>>,
    headers: HeaderMap,
    Path(session): Path<String>,
    switch: Result<Json<SceneSwitch>, JsonRejection>,
) -> Result<Json<SceneNow>, ApiError> {
    let world = authorised(&state, &headers, &session)?;
    let switch = body(switch)?;
    let edited = world
        .switch_scene(
            state.store().cloned(),
            switch.base_revision,
            state.clock.now(),
            &switch.scene,
        )
        .await
        .map_err(|err| ApiError::from_edit(&err))?;
    tracing::info!(
        session,
        scene = switch.scene,
        revision = edited.revision,
        "scene switched through the API"
    );
    Ok(Json(SceneNow::of(&world, &edited)))
}

/// The session's phantoms: proxies of real surfaces that take the virtual objects' shadows
/// and light.
#[derive(Debug, Serialize, ToSchema)]
pub struct Phantoms {
    /// The revision of the session's shared state.
    pub revision: u64,
    /// As a scene file gives them, every default spelled out.
    #[schema(value_type = Vec<Object>)]
    pub phantoms: Vec<PhantomSpec>,
}

/// Reads the session's phantoms.
#[utoipa::path(
    get,
    path = "/api/v1/sessions/{session}/phantoms",
    params(("session" = String, Path, description = "The session's name")),
    responses(
        (status = 200, description = "The phantoms now", body = Phantoms),
        (status = 401, description = "Not this session's operator token", body = ApiError),
        (status = 404, description = "No such session", body = ApiError),
    ),
    security(("operator_token" = []))
)]
async fn get_phantoms(
    State(state): State<Arc<ServerState>>,
    headers: HeaderMap,
    Path(session): Path<String>,
) -> Result<Json<Phantoms>, ApiError> {
    let world = authorised(&state, &headers, &session)?;
    let exported = world.exported().await;
    Ok(Json(phantoms_after(&exported)))
}

/// A phantom to add or replace.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PhantomEdit {
    /// As a scene file's `phantoms` entry gives it; its `id` must be the path's.
    #[schema(value_type = Object)]
    pub phantom: PhantomSpec,
    /// The revision this edit was made on; refused with `conflict` if the session has moved on.
    pub base_revision: Option<u64>,
}

/// The phantoms of an edit's or an export's stage.
fn phantoms_after(edited: &Exported) -> Phantoms {
    Phantoms {
        revision: edited.revision,
        phantoms: edited.stage.phantom_specs(),
    }
}

/// Adds the phantom, or replaces the one with its id; its shadows are computed before the
/// answer, which is durable.
#[utoipa::path(
    put,
    path = "/api/v1/sessions/{session}/phantoms/{id}",
    params(
        ("session" = String, Path, description = "The session's name"),
        ("id" = String, Path, description = "The phantom's id"),
    ),
    request_body = PhantomEdit,
    responses(
        (status = 200, description = "Every phantom now, and the new revision", body = Phantoms),
        (status = 400, description = "Not a phantom, or the path's id is not the phantom's", body = ApiError),
        (status = 401, description = "Not this session's operator token", body = ApiError),
        (status = 404, description = "No such session", body = ApiError),
        (status = 409, description = "The base revision is stale", body = ApiError),
        (status = 413, description = "Over 64 KiB", body = ApiError),
        (status = 422, description = "The phantom is invalid", body = ApiError),
    ),
    security(("operator_token" = []))
)]
async fn set_phantom(
    State(state): State<Arc<ServerState>>,
    headers: HeaderMap,
    Path((session, id)): Path<(String, String)>,
    edit: Result<Json<PhantomEdit>, JsonRejection>,
) -> Result<Json<Phantoms>, ApiError> {
    let world = authorised(&state, &headers, &session)?;
    let edit = body(edit)?;
    if edit.phantom.id != id {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            "bad_request",
            format!(
                "the path names phantom {id:?}, the body {:?}",
                edit.phantom.id
            ),
        ));
    }
    // Read and changed under the edit guard: two edits of the phantoms both land.
    let editing = Arc::clone(&world);
    let phantom = edit.phantom;
    let edited = edit_state(&state, &world, edit.base_revision, move |now| {
        Ok(SharedState {
            phantoms: Some(editing.stage().phantom_specs_with(phantom)),
            ..now
        })
    })
    .await?;
    tracing::info!(
        session,
        phantom = id,
        revision = edited.revision,
        "phantom set through the API"
    );
    Ok(Json(phantoms_after(&edited)))
}

/// Removes the phantom; durable when answered.
#[utoipa::path(
    delete,
    path = "/api/v1/sessions/{session}/phantoms/{id}",
    params(
        ("session" = String, Path, description = "The session's name"),
        ("id" = String, Path, description = "The phantom's id"),
        Revision,
    ),
    responses(
        (status = 200, description = "Every phantom now, and the new revision", body = Phantoms),
        (status = 401, description = "Not this session's operator token", body = ApiError),
        (status = 404, description = "No such session", body = ApiError),
        (status = 409, description = "The base revision is stale", body = ApiError),
        (status = 422, description = "No such phantom", body = ApiError),
    ),
    security(("operator_token" = []))
)]
async fn remove_phantom(
    State(state): State<Arc<ServerState>>,
    headers: HeaderMap,
    Path((session, id)): Path<(String, String)>,
    revision: Result<Query<Revision>, QueryRejection>,
) -> Result<Json<Phantoms>, ApiError> {
    let world = authorised(&state, &headers, &session)?;
    let Query(revision) = revision
        .map_err(|rejection| ApiError::from_status(rejection.status(), rejection.body_text()))?;
    let editing = Arc::clone(&world);
    let removed = id.clone();
    let edited = edit_state(&state, &world, revision.base_revision, move |now| {
        let mut phantoms = editing.stage().phantom_specs();
        let ids: Vec<String> = phantoms.iter().map(|p| p.id.clone()).collect();
        phantoms.retain(|p| p.id != removed);
        if phantoms.len() == ids.len() {
            return Err(format!(
                "no phantom has id {removed:?} (the phantoms are {ids:?})"
            ));
        }
        Ok(SharedState {
            phantoms: Some(phantoms),
            ..now
        })
    })
    .await?;
    tracing::info!(
        session,
        phantom = id,
        revision = edited.revision,
        "phantom removed through the API"
    );
    Ok(Json(phantoms_after(&edited)))
}

/// Whether the session's show is on.
#[derive(Debug, Serialize, ToSchema)]
pub struct ShowNow {
    /// The revision of the session's shared state.
    pub revision: u64,
    /// `running`: frames show the scene; `stopped`: each user's camera frames come back as
    /// they came.
    #[schema(value_type = String)]
    pub show: Show,
}

/// Reads whether the session's show is on.
#[utoipa::path(
    get,
    path = "/api/v1/sessions/{session}/show",
    params(("session" = String, Path, description = "The session's name")),
    responses(
        (status = 200, description = "The show now", body = ShowNow),
        (status = 401, description = "Not this session's operator token", body = ApiError),
        (status = 404, description = "No such session", body = ApiError),
    ),
    security(("operator_token" = []))
)]
async fn get_show(
    State(state): State<Arc<ServerState>>,
    headers: HeaderMap,
    Path(session): Path<String>,
) -> Result<Json<ShowNow>, ApiError> {
    let world = authorised(&state, &headers, &session)?;
    let exported = world.exported().await;
    Ok(Json(ShowNow {
        revision: exported.revision,
        show: exported.state.show,
    }))
}

/// A show to start or stop.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ShowChange {
    /// `running` or `stopped`.
    #[schema(value_type = String)]
    pub show: Show,
    /// The revision this edit was made on; refused with `conflict` if the session has moved on.
    pub base_revision: Option<u64>,
}

/// Starts or stops the session's show. Stopped, every user's camera frames come back as they
/// came, with nothing virtual; started, the scene is back, its fire burning from the start.
/// Durable when answered.
#[utoipa::path(
    put,
    path = "/api/v1/sessions/{session}/show",
    params(("session" = String, Path, description = "The session's name")),
    request_body = ShowChange,
    responses(
        (status = 200, description = "The show now, and the new revision", body = ShowNow),
        (status = 400, description = "Not a show change", body = ApiError),
        (status = 401, description = "Not this session's operator token", body = ApiError),
        (status = 404, description = "No such session", body = ApiError),
        (status = 409, description = "The base revision is stale", body = ApiError),
        (status = 422, description = "Neither `running` nor `stopped`", body = ApiError),
    ),
    security(("operator_token" = []))
)]
async fn set_show(
    State(state): State<Arc<ServerState>>,
    headers: HeaderMap,
    Path(session): Path<String>,
    change: Result<Json<ShowChange>, JsonRejection>,
) -> Result<Json<ShowNow>, ApiError> {
    let world = authorised(&state, &headers, &session)?;
    let change = body(change)?;
    let show = change.show;
    let edited = edit_state(&state, &world, change.base_revision, move |now| {
        Ok(SharedState { show, ..now })
    })
    .await?;
    tracing::info!(
        session,
        ?show,
        revision = edited.revision,
        "show set through the API"
    );
    Ok(Json(ShowNow {
        revision: edited.revision,
        show: edited.state.show,
    }))
}

/// Where the session's vehicle is.
#[derive(Debug, Serialize, ToSchema)]
pub struct VehicleNow {
    /// The revision of the session's shared state.
    pub revision: u64,
    /// World metres from its start.
    pub position: [f32; 3],
}

/// Reads where the session's vehicle is.
#[utoipa::path(
    get,
    path = "/api/v1/sessions/{session}/vehicle",
    params(("session" = String, Path, description = "The session's name")),
    responses(
        (status = 200, description = "The vehicle now", body = VehicleNow),
        (status = 401, description = "Not this session's operator token", body = ApiError),
        (status = 404, description = "No such session", body = ApiError),
    ),
    security(("operator_token" = []))
)]
async fn get_vehicle(
    State(state): State<Arc<ServerState>>,
    headers: HeaderMap,
    Path(session): Path<String>,
) -> Result<Json<VehicleNow>, ApiError> {
    let world = authorised(&state, &headers, &session)?;
    let exported = world.exported().await;
    Ok(Json(VehicleNow {
        revision: exported.revision,
        position: exported.state.vehicle.position,
    }))
}

/// A place to move the vehicle to.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct VehicleMove {
    /// World metres from its start, each within 100 km.
    pub position: [f32; 3],
    /// The revision this edit was made on; refused with `conflict` if the session has moved on.
    pub base_revision: Option<u64>,
}

/// `vehicle` refused in the API's words where it is out of bounds.
fn check_vehicle(vehicle: &Vehicle) -> Result<(), ApiError> {
    vehicle
        .validate()
        .map_err(|reason| ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, "invalid", reason))
}

/// Moves the session's vehicle: the room, with everyone in it, travels through the virtual
/// world, and the surround's sphere (a scene's `surround.radius_m`) stays put there, so that
/// it moves past every view from the next frame on. Durable when answered.
#[utoipa::path(
    put,
    path = "/api/v1/sessions/{session}/vehicle",
    params(("session" = String, Path, description = "The session's name")),
    request_body = VehicleMove,
    responses(
        (status = 200, description = "The vehicle now, and the new revision", body = VehicleNow),
        (status = 400, description = "Not a place to move to", body = ApiError),
        (status = 401, description = "Not this session's operator token", body = ApiError),
        (status = 404, description = "No such session", body = ApiError),
        (status = 409, description = "The base revision is stale", body = ApiError),
        (status = 422, description = "A coordinate not finite, or past 100 km", body = ApiError),
    ),
    security(("operator_token" = []))
)]
async fn set_vehicle(
    State(state): State<Arc<ServerState>>,
    headers: HeaderMap,
    Path(session): Path<String>,
    change: Result<Json<VehicleMove>, JsonRejection>,
) -> Result<Json<VehicleNow>, ApiError> {
    let world = authorised(&state, &headers, &session)?;
    let change = body(change)?;
    let vehicle = Vehicle {
        position: change.position,
    };
    check_vehicle(&vehicle)?;
    let edited = edit_state(&state, &world, change.base_revision, move |now| {
        Ok(SharedState { vehicle, ..now })
    })
    .await?;
    tracing::info!(
        session,
        position = ?vehicle.position,
        revision = edited.revision,
        "vehicle moved through the API"
    );
    Ok(Json(VehicleNow {
        revision: edited.revision,
        position: edited.state.vehicle.position,
    }))
}

/// What to mint.
#[derive(Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct MintRequest {
    /// Seconds the token stays valid: 1 to 86400, default 900.
    pub ttl_s: Option<f64>,
    /// The visitor page's address for the kiosk (an `http://` or `https://` URL, at most 2048
    /// bytes): the answer gives it with the token added, and as a QR code.
    pub link: Option<String>,
}

/// A visitor token for one hello.
#[derive(Debug, Serialize, ToSchema)]
pub struct MintedToken {
    /// The hello's `token`: admits one visitor to this session, once.
    pub token: String,
    /// Seconds until it expires.
    pub expires_in_s: f64,
    /// The request's `link` with `token=` added to its query, where the request gave one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub link: Option<String>,
    /// That link as a QR code, an SVG document.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub qr_svg: Option<String>,
}

/// Mints a single-use visitor token (for a kiosk): signed, expiring, refused after first use.
#[utoipa::path(
    post,
    path = "/api/v1/sessions/{session}/tokens",
    params(("session" = String, Path, description = "The session's name")),
    request_body(content = MintRequest, description = "Optional; the default lifetime is 15 minutes"),
    responses(
        (status = 201, description = "The token", body = MintedToken),
        (status = 400, description = "A bad lifetime or body", body = ApiError),
        (status = 401, description = "Not this session's operator token", body = ApiError),
        (status = 404, description = "No such session", body = ApiError),
    ),
    security(("operator_token" = []))
)]
async fn mint_token(
    State(state): State<Arc<ServerState>>,
    headers: HeaderMap,
    Path(session): Path<String>,
    body: Result<Bytes, BytesRejection>,
) -> Result<(StatusCode, Json<MintedToken>), ApiError> {
    let world = authorised(&state, &headers, &session)?;
    let body =
        body.map_err(|rejection| ApiError::from_status(rejection.status(), rejection.body_text()))?;
    let request: MintRequest = if body.is_empty() {
        MintRequest::default()
    } else {
        serde_json::from_slice(&body).map_err(|err| {
            ApiError::new(
                StatusCode::BAD_REQUEST,
                "bad_request",
                format!("not a valid request: {err}"),
            )
        })?
    };
    let ttl = match request.ttl_s {
        None => DEFAULT_TTL,
        Some(s) if s.is_finite() && s >= 1.0 && s <= MAX_TTL.as_secs_f64() => {
            Duration::from_secs_f64(s)
        }
        Some(s) => {
            return Err(ApiError::new(
                StatusCode::BAD_REQUEST,
                "bad_request",
                format!("ttl_s must be 1 to {} seconds, got {s}", MAX_TTL.as_secs()),
            ));
        }
    };
    let link = request.link.as_deref().map(kiosk_link).transpose()?;
    let minted = state.tokens.mint(&world.name, ttl, state.clock.now());
    let link = link.map(|base| with_token(&base, &minted.token));
    let qr_svg = link.as_deref().map(qr_svg).transpose()?;
    tracing::info!(session, ttl_s = ttl.as_secs_f64(), "visitor token minted");
    Ok((
        StatusCode::CREATED,
        Json(MintedToken {
            token: minted.token,
            expires_in_s: minted.expires_in.as_secs_f64(),
            link,
            qr_svg,
        }),
    ))
}

/// The longest kiosk link a token is minted for.
pub const MAX_LINK_BYTES: usize = 2048;

/// A kiosk link as given, when it is one: `http` or `https`, printable, without a fragment.
fn kiosk_link(link: &str) -> Result<String, ApiError> {
    let refuse = |why: &str| {
        Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            "bad_request",
            format!("link {why}"),
        ))
    };
    if link.len() > MAX_LINK_BYTES {
        return refuse(&format!(
            "is {} bytes, at most {MAX_LINK_BYTES}",
            link.len()
        ));
    }
    if !(link.starts_with("http://") || link.starts_with("https://")) {
        return refuse("must start with http:// or https://");
    }
    if link.chars().any(|c| c.is_control() || c.is_whitespace()) || link.contains('#') {
        return refuse("may have no spaces, control characters or fragment");
    }
    let query = link.split_once('?').map_or("", |(_, q)| q);
    if query
        .split('&')
        .any(|pair| pair == "token" || pair.starts_with("token="))
    {
        return refuse("already has a token; give the page's address without one");
    }
    Ok(link.to_owned())
}

/// `link` with `token=TOKEN` added to its query (minted tokens are URL-safe).
fn with_token(link: &str, token: &str) -> String {
    let join = if !link.contains('?') {
        "?"
    } else if link.ends_with('?') || link.ends_with('&') {
        ""
    } else {
        "&"
    };
    format!("{link}{join}token={token}")
}

/// `text` as a QR code, an SVG document with a quiet zone.
fn qr_svg(text: &str) -> Result<String, ApiError> {
    let code = qrcode::QrCode::new(text.as_bytes()).map_err(|err| {
        ApiError::new(
            StatusCode::BAD_REQUEST,
            "bad_request",
            format!("link cannot be a QR code: {err}"),
        )
    })?;
    Ok(code
        .render::<qrcode::render::svg::Color<'_>>()
        .min_dimensions(240, 240)
        .build())
}

/// This document.
#[utoipa::path(
    get,
    path = "/api/v1/openapi.json",
    responses((status = 200, description = "The OpenAPI document of this API"))
)]
async fn openapi_json() -> Json<utoipa::openapi::OpenApi> {
    Json(openapi())
}
