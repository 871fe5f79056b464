//! CORS against the real service: off by default (no CORS headers, whatever the `Origin`);
//! with `server.cors_origins`, a listed origin is echoed (simple requests and preflights, its
//! writes pass the cross-site check, the token still needed), any other origin gets nothing.

use crate::api::helpers::*;

const APP: &str = "https://tools.studio.lan";
const EVIL: &str = "https://evil.example";

fn cors_headers(r: &crate::client::Response) -> Vec<String> {
    r.headers()
        .keys()
        .filter(|k| k.as_str().starts_with("access-control-"))
        .map(|k| k.to_string())
        .collect()
}

fn allow_origin(r: &crate::client::Response) -> Option<String> {
    r.headers()
        .get("access-control-allow-origin")
        .map(|v| v.to_str().unwrap().to_string())
}

async fn preflight(app: &TestApp, origin: &str) -> crate::client::Response {
    app.client
        .request(crate::client::Method::OPTIONS, app.url("/v1/takes"))
        .header("origin", origin)
        .header("access-control-request-method", "POST")
        .header(
            "access-control-request-headers",
            "authorization,content-type",
        )
        .send()
        .await
        .unwrap()
}

#[tokio::test]
async fn no_cors_headers_by_default() {
    let app = spawn_app(Options::default()).await;
    for origin in [APP, EVIL] {
        let r = app
            .client
            .get(app.url("/v1/model"))
            .header("origin", origin)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200);
        assert!(cors_headers(&r).is_empty(), "{:?}", r.headers());
        let r = preflight(&app, origin).await;
        assert!(cors_headers(&r).is_empty(), "{:?}", r.headers());
    }
    // A write from another origin is still refused.
    let r = app
        .client
        .post(app.url("/v1/takes?name=x&format=c3d"))
        .header("origin", APP)
        .body(std::fs::read(sample("c3d/07_12.c3d")).unwrap())
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 403);
    app.stop().await;
}

#[tokio::test]
async fn a_configured_origin_is_echoed_and_others_are_not() {
    let app = spawn_app(Options {
        cors_origins: vec![APP.into()],
        tokens: vec!["secret".into()],
        ..Options::default()
    })
    .await;
    let r = app
        .client
        .get(app.url("/v1/model"))
        .header("origin", APP)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(allow_origin(&r).as_deref(), Some(APP));
    let exposed = r.headers()["access-control-expose-headers"]
        .to_str()
        .unwrap()
        .to_ascii_lowercase();
    assert!(
        exposed.contains("etag") && exposed.contains("retry-after"),
        "{exposed}"
    );
    let r = app
        .client
        .get(app.url("/v1/model"))
        .header("origin", EVIL)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(allow_origin(&r), None, "{:?}", r.headers());

    // The preflight of a write with a token: answered for the listed origin only.
    let r = preflight(&app, APP).await;
    assert!(r.status().is_success(), "{}", r.status());
    assert_eq!(allow_origin(&r).as_deref(), Some(APP));
    let methods = r.headers()["access-control-allow-methods"]
        .to_str()
        .unwrap()
        .to_string();
    assert!(methods.contains("POST"), "{methods}");
    let headers = r.headers()["access-control-allow-headers"]
        .to_str()
        .unwrap()
        .to_ascii_lowercase();
    assert!(
        headers.contains("authorization") && headers.contains("content-type"),
        "{headers}"
    );
    assert_eq!(allow_origin(&preflight(&app, EVIL).await), None);

    // The listed origin's write passes the cross-site check (a browser sends cross-site), and
    // still needs the token; another origin's is refused.
    let post = |origin: &'static str, token: Option<&'static str>| {
        let mut r = app
            .client
            .post(app.url("/v1/takes?format=c3d"))
            .header("origin", origin)
            .header("sec-fetch-site", "cross-site")
            .body(std::fs::read(sample("c3d/07_12.c3d")).unwrap());
        if let Some(t) = token {
            r = r.bearer_auth(t);
        }
        r.send()
    };
    assert_eq!(post(APP, None).await.unwrap().status(), 401);
    let ok = post(APP, Some("secret")).await.unwrap();
    assert_eq!(ok.status(), 201);
    assert_eq!(allow_origin(&ok).as_deref(), Some(APP));
    assert_eq!(post(EVIL, Some("secret")).await.unwrap().status(), 403);
    app.stop().await;
}

#[test]
fn origins_that_are_not_origins_are_refused() {
    for bad in [
        "*",
        "https://tools.studio.lan/",
        "tools.studio.lan",
        "https://a/b",
        "ftp://x",
    ] {
        let e = mocapdb::http::Hosts::loopback()
            .with_cors_origins(&[bad.to_string()])
            .unwrap_err();
        assert!(e.contains("server.cors_origins"), "{e}");
    }
    assert!(mocapdb::http::Hosts::loopback()
        .with_cors_origins(&["http://localhost:5173".into(), "https://[::1]:8443".into()])
        .is_ok());
}
