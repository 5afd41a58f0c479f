//! The browser clients, embedded in the binary: the visitor's MR window at `/`, a projector's
//! dome display at `/display`, the operator console at `/console`, and their scripts and
//! stylesheet under `/web/`. The sources are `web/` at the repository's root (plain ES modules,
//! no build step); they speak only the documented protocol and the operator API.
//!
//! Every page is sent with a content security policy that lets it load and connect to nothing
//! but this server, and no referrer, since a kiosk link carries its token in the URL.

use axum::Router;
use axum::extract::Path;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;

/// One embedded file: where it is served, its type, and its bytes.
#[derive(Debug, Clone, Copy)]
pub struct Asset {
    /// The URL path it is served at.
    pub path: &'static str,
    /// Its path under `web/` in the repository.
    pub source: &'static str,
    pub content_type: &'static str,
    pub body: &'static str,
}

macro_rules! asset {
    ($path:literal, $source:literal, $type:expr) => {
        Asset {
            path: $path,
            source: $source,
            content_type: $type,
            body: include_str!(concat!("../../web/", $source)),
        }
    };
}

const HTML: &str = "text/html; charset=utf-8";
const JS: &str = "text/javascript; charset=utf-8";

/// Every file the pages need, each served at its path.
pub const ASSETS: &[Asset] = &[
    asset!("/", "pages/index.html", HTML),
    asset!("/display", "pages/display.html", HTML),
    asset!("/console", "pages/console.html", HTML),
    asset!(
        "/web/style.css",
        "pages/style.css",
        "text/css; charset=utf-8"
    ),
    asset!("/web/icon.svg", "pages/icon.svg", "image/svg+xml"),
    asset!("/web/lib/protocol.js", "lib/protocol.js", JS),
    asset!("/web/lib/client.js", "lib/client.js", JS),
    asset!("/web/lib/pose.js", "lib/pose.js", JS),
    asset!("/web/ui/common.js", "ui/common.js", JS),
    asset!("/web/ui/visitor.js", "ui/visitor.js", JS),
    asset!("/web/ui/display.js", "ui/display.js", JS),
    asset!("/web/ui/console.js", "ui/console.js", JS),
];

/// What a page may load and reach: this server only. Images may also be `data:` and `blob:`
/// URLs (the kiosk QR code, decoded frames), media the camera's stream. [`policy`] adds the
/// WebSocket's own address to `connect-src`.
pub const CONTENT_SECURITY_POLICY: &str = "default-src 'none'; script-src 'self'; \
     style-src 'self'; img-src 'self' data: blob:; media-src 'self' blob: mediastream:; \
     connect-src 'self'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'";

/// The policy for a page asked for at `host` (the request's `Host`): `connect-src 'self'`
/// covers the page's own `ws:` and `wss:` in current browsers, and older WebKit needs them
/// named. A host that is not a plain `name[:port]` is left out.
pub fn policy(host: Option<&str>) -> String {
    let plain = |h: &&str| {
        !h.is_empty()
            && h.len() <= 255
            && h.chars()
                .all(|c| c.is_ascii_alphanumeric() || ".-:[]".contains(c))
    };
    match host.filter(plain) {
        Some(host) => CONTENT_SECURITY_POLICY.replace(
            "connect-src 'self'",
            &format!("connect-src 'self' ws://{host} wss://{host}"),
        ),
        None => CONTENT_SECURITY_POLICY.to_owned(),
    }
}

/// The pages' routes, ready to merge into the server's router.
pub fn router() -> Router {
    let mut router = Router::new();
    for asset in ASSETS.iter().filter(|a| !a.path.starts_with("/web/")) {
        router = router.route(
            asset.path,
            get(move |headers: HeaderMap| async move { serve(asset, &headers) }),
        );
    }
    router.route("/web/{*file}", get(web_file))
}

async fn web_file(Path(file): Path<String>, headers: HeaderMap) -> Response {
    let path = format!("/web/{file}");
    match ASSETS.iter().find(|a| a.path == path) {
        Some(asset) => serve(asset, &headers),
        None => (StatusCode::NOT_FOUND, format!("no file {path:?} here\n")).into_response(),
    }
}

fn serve(asset: &'static Asset, request: &HeaderMap) -> Response {
    let host = request.get(header::HOST).and_then(|h| h.to_str().ok());
    let policy = HeaderValue::from_str(&policy(host))
        .unwrap_or_else(|_| HeaderValue::from_static(CONTENT_SECURITY_POLICY));
    let mut response = asset.body.into_response();
    let headers = response.headers_mut();
    headers.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static(asset.content_type),
    );
    // The pages change with the binary: always ask, so an upgrade is seen at the next load.
    headers.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    headers.insert(header::CONTENT_SECURITY_POLICY, policy);
    headers.insert(
        header::REFERRER_POLICY,
        HeaderValue::from_static("no-referrer"),
    );
    headers.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    response
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::body::Body;
    use axum::http::Request;
    use tower::ServiceExt;

    /// Every file under `web/` that a page loads is embedded: the pages, the stylesheet and
    /// every module of `lib/` and `ui/`.
    #[test]
    fn every_page_module_and_stylesheet_is_embedded() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../web");
        let mut on_disk = Vec::new();
        for folder in ["pages", "lib", "ui"] {
            for entry in std::fs::read_dir(root.join(folder)).expect("web/ has its folders") {
                let name = entry.expect("a readable entry").file_name();
                on_disk.push(format!("{folder}/{}", name.to_string_lossy()));
            }
        }
        on_disk.sort();
        let mut embedded: Vec<String> = ASSETS.iter().map(|a| a.source.to_owned()).collect();
        embedded.sort();
        assert_eq!(
            embedded, on_disk,
            "web/ and ASSETS must list the same files"
        );
    }

    /// Every relative import and every `src`/`href` in the pages names an embedded path, so
    /// nothing a page needs is missing and nothing comes from elsewhere.
    #[test]
    fn pages_load_only_embedded_files() {
        let served: Vec<&str> = ASSETS.iter().map(|a| a.path).collect();
        for asset in ASSETS {
            for quote in ["src=\"", "href=\""] {
                for part in asset.body.split(quote).skip(1) {
                    let target = part.split('"').next().unwrap_or_default();
                    assert!(
                        served.contains(&target),
                        "{} loads {target:?}, which is not served here",
                        asset.source
                    );
                }
            }
            if asset.content_type == JS {
                let folder = asset.path.rsplit_once('/').map_or("", |(f, _)| f);
                for line in asset.body.lines().filter(|l| l.contains(" from '")) {
                    let target = line
                        .split(" from '")
                        .nth(1)
                        .and_then(|t| t.split('\'').next());
                    let target = target.expect("an import names a module");
                    let resolved = resolve(folder, target);
                    assert!(
                        served.contains(&resolved.as_str()),
                        "{} imports {target:?} ({resolved}), which is not served here",
                        asset.source
                    );
                }
            }
        }
        assert!(ASSETS.iter().any(|a| a.content_type == HTML));
    }

    fn resolve(folder: &str, target: &str) -> String {
        let mut parts: Vec<&str> = folder.split('/').filter(|p| !p.is_empty()).collect();
        for piece in target.split('/') {
            match piece {
                "." => {}
                ".." => {
                    parts.pop();
                }
                other => parts.push(other),
            }
        }
        format!("/{}", parts.join("/"))
    }

    #[tokio::test]
    async fn pages_are_served_with_their_type_and_policy_and_others_are_not_found() {
        for asset in ASSETS {
            let request = Request::get(asset.path)
                .body(Body::empty())
                .expect("a request");
            let response = router().oneshot(request).await.expect("an answer");
            assert_eq!(response.status(), StatusCode::OK, "{}", asset.path);
            let headers = response.headers();
            assert_eq!(headers[header::CONTENT_TYPE], asset.content_type);
            assert_eq!(
                headers[header::CONTENT_SECURITY_POLICY],
                CONTENT_SECURITY_POLICY,
                "no Host, no address added"
            );
            assert_eq!(headers[header::REFERRER_POLICY], "no-referrer");
        }
        let request = Request::get("/")
            .header(header::HOST, "dome.local:8080")
            .body(Body::empty())
            .expect("a request");
        let response = router().oneshot(request).await.expect("an answer");
        let csp = response.headers()[header::CONTENT_SECURITY_POLICY]
            .to_str()
            .expect("text");
        assert!(csp.contains("connect-src 'self' ws://dome.local:8080 wss://dome.local:8080;"));
        assert_eq!(policy(Some("evil; script-src *")), CONTENT_SECURITY_POLICY);
        assert_eq!(policy(Some("")), CONTENT_SECURITY_POLICY);

        let request = Request::get("/web/../Cargo.toml")
            .body(Body::empty())
            .expect("a request");
        let response = router().oneshot(request).await.expect("an answer");
        assert_eq!(response.status(), StatusCode::NOT_FOUND);
    }
}
