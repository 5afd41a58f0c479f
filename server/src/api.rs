//! The operator API: JSON over HTTP under `/api/v1/`, each session's routes authorised by that
//! session's operator token (`Authorization: Bearer ...`). Its OpenAPI document is generated
//! from the handlers below (utoipa) and served at `/api/v1/openapi.json`.
//!
//! Every refusal is a 4xx with a JSON body `{"error": {"code", "message"}}` and changes nothing.

use std::sync::Arc;
use std::time::Duration;

use axum::Json;
use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{DefaultBodyLimit, Path, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use utoipa::{OpenApi, ToSchema};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use crate::config::constant_time_eq;
use crate::frame_slot::UserId;
use crate::state::ServerState;
use crate::tokens::{DEFAULT_TTL, MAX_TTL};
use crate::world::World;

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
        .routes(routes!(mint_token))
        .routes(routes!(openapi_json))
}

/// What went wrong, for people and for programs.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct ErrorBody {
    /// Stable: `unauthorized`, `unknown_session`, `unknown_user`, `bad_request`,
    /// `payload_too_large`.
    pub code: &'static str,
    /// For people; not stable.
    pub message: String,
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

    /// A body axum refused with `status` (too large, unreadable).
    fn from_status(status: StatusCode, message: String) -> Self {
        let code = if status == StatusCode::PAYLOAD_TOO_LARGE {
            "payload_too_large"
        } else {
            "bad_request"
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

/// Whether `headers` carry the operator token of the session named `name`.
fn operates(state: &ServerState, headers: &HeaderMap, name: &str) -> bool {
    let (Some(given), Some(session)) = (bearer(headers), state.config.session(name)) else {
        return false;
    };
    session
        .operator_token
        .as_ref()
        .is_some_and(|t| constant_time_eq(t.as_bytes(), given.as_bytes()))
}

/// The world of session `name`, when the request carries its operator token. An unknown
/// session and a wrong token are told apart only to a caller who operates some session.
fn authorised<'a>(
    state: &'a ServerState,
    headers: &HeaderMap,
    name: &str,
) -> Result<&'a Arc<World>, ApiError> {
    if operates(state, headers, name) {
        return state.world(name).ok_or_else(|| {
            ApiError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                "starting",
                "the sessions are still starting",
            )
        });
    }
    let operates_any = state
        .config
        .sessions
        .iter()
        .any(|s| operates(state, headers, &s.name));
    if operates_any && state.config.session(name).is_none() {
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
    /// The scene's name.
    pub scene: String,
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
        .filter(|w| operates(&state, &headers, &w.name))
        .map(|w| SessionSummary {
            name: w.name.clone(),
            scene: w.scene.name.clone(),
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
    /// Every light users may control, as in the protocol's `lights` message.
    #[schema(value_type = Vec<Object>)]
    pub lights: Vec<mrdome_protocol::LightSpec>,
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
        lights: world.lights.current(),
    }))
}

/// What to mint.
#[derive(Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct MintRequest {
    /// Seconds the token stays valid: 1 to 86400, default 900.
    pub ttl_s: Option<f64>,
}

/// A visitor token for one hello.
#[derive(Debug, Serialize, ToSchema)]
pub struct MintedToken {
    /// The hello's `token`: admits one visitor to this session, once.
    pub token: String,
    /// Seconds until it expires.
    pub expires_in_s: f64,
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
    let minted = state.tokens.mint(&world.name, ttl, state.clock.now());
    tracing::info!(session, ttl_s = ttl.as_secs_f64(), "visitor token minted");
    Ok((
        StatusCode::CREATED,
        Json(MintedToken {
            token: minted.token,
            expires_in_s: minted.expires_in.as_secs_f64(),
        }),
    ))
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
