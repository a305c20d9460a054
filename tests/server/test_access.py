"""Every route needs a valid token, writing a write token; revoking acts at once; no URL leaves the store."""

from __future__ import annotations

import json

import pytest

from labflow.server import tokens
from labflow.server.tokens import TOKENS_FILE
from labflow.store.bundle import export_bundle
from tests.server.conftest import lineage


def _routes(rid: str) -> list[tuple[str, str, bytes | None]]:
    body = json.dumps({"refs": [rid], "ids": [rid], "have": []}).encode()
    return [("GET", "/", None), ("GET", "/records", None), ("GET", f"/records/{rid}", None),
            ("GET", f"/records/{rid}/arrays/height", None), ("GET", f"/records/{rid}/bundle", None),
            ("GET", f"/records/{rid}/lineage", None), ("GET", f"/records/{rid}/page", None),
            ("GET", f"/records/{rid}/package", None), ("GET", f"/records/{rid}/package/manifest.json", None),
            ("GET", "/colourbar.png", None), ("GET", "/no/such/route", None), ("GET", "/api/access", None),
            ("POST", "/api/missing", body), ("POST", "/api/closure", body), ("POST", "/api/bundle", body),
            ("POST", "/api/bundles", b"HDF5 bytes")]


def test_every_route_refuses_a_missing_or_wrong_token(store, served, keys):
    a, _, _ = lineage(store)
    server = served(store)
    wrong = "0" * 64
    for method, path, body in _routes(a.id):
        for headers in ({}, {"Authorization": f"Bearer {wrong}"}, {"Authorization": "Basic dXNlcjpwdw=="},
                        {"Authorization": f"Bearer {keys['read']}x"}, {"Cookie": f"labflow_token={wrong}"}):
            r = server.request(method, path, body=body, headers=headers)
            assert r.status == 401, (method, path, headers, r.status)
            assert r.headers["www-authenticate"] == "Bearer"
    # and the same routes answer a valid token (the wrong route with 404)
    for method, path, body in _routes(a.id)[:-1]:
        r = server.request(method, path, keys["read"], body)
        not_here = path == "/no/such/route" or path.endswith(("/page", "/package", "/manifest.json"))
        expected = 404 if not_here else 303 if path == "/" else 200  # a design is no report nor handoff
        assert r.status == expected, (path, r.body[:200])


def test_a_read_token_cannot_push_and_public_read_never_writes(store, served, keys, tmp_path):
    a, lay, _ = lineage(store)
    bundle = tmp_path / "b.h5"
    export_bundle(store, [lay.id], bundle)
    server = served(store)
    r = server.request("POST", "/api/bundles", keys["read"], bundle.read_bytes())
    assert r.status == 403 and "write token" in r.json()["error"]
    public = served(store, public_read=True)
    assert public.request("GET", "/records").status == 200
    assert public.request("GET", f"/records/{a.id}").status == 200
    assert public.request("POST", "/api/bundles", body=bundle.read_bytes()).status == 401
    assert public.request("GET", "/records", "f" * 64).status == 401  # a wrong token is still refused


def test_revoke_takes_effect_on_the_next_request(store, served, keys):
    server = served(store)
    assert server.request("GET", "/records", keys["write"]).status == 200
    tokens.revoke(store.root, "write-test")
    assert server.request("GET", "/records", keys["write"]).status == 401
    assert server.request("GET", "/records", keys["read"]).status == 200
    _, fresh = tokens.create(store.root, "read", "new")
    assert server.request("GET", "/records", fresh).status == 200


def test_the_token_file_holds_only_hashes_and_a_damaged_one_refuses_all(store, served, keys):
    text = (store.root / TOKENS_FILE).read_text()
    assert keys["read"] not in text and keys["write"] not in text
    assert (store.root / TOKENS_FILE).stat().st_mode & 0o077 == 0
    server = served(store)
    (store.root / TOKENS_FILE).write_text("{not json")
    r = server.request("GET", "/records", keys["read"])
    assert r.status == 503 and b"token file" in r.body


def test_the_login_cookie_reads_but_never_writes(store, served, keys, tmp_path):
    _, lay, _ = lineage(store)
    server = served(store)
    r = server.request("POST", "/login", body=f"token={keys['write']}".encode(),
                       headers={"Content-Type": "application/x-www-form-urlencoded"})
    assert r.status == 303
    cookie = r.headers["set-cookie"].split(";")[0]
    assert "httponly" in r.headers["set-cookie"].lower()
    assert server.request("GET", "/records", headers={"Cookie": cookie}).status == 200
    export_bundle(store, [lay.id], tmp_path / "b.h5")
    r = server.request("POST", "/api/bundles", body=(tmp_path / "b.h5").read_bytes(),
                       headers={"Cookie": cookie})
    assert r.status == 403
    bad = server.request("POST", "/login", body=b"token=" + b"1" * 64,
                         headers={"Content-Type": "application/x-www-form-urlencoded"})
    assert bad.status == 401 and "set-cookie" not in bad.headers


TRAVERSALS = ["../../../../etc/passwd", "..%2F..%2F..%2Fetc%2Fpasswd", "%2Fetc%2Fpasswd", "/etc/passwd",
              "..", "%2E%2E", "catalog.sqlite", "..%2Fcatalog.sqlite", "%00", "abc%00def",
              "..%5C..%5Cwin.ini", "%252E%252E%252Fcatalog.sqlite"]


@pytest.mark.parametrize("bad", TRAVERSALS)
def test_traversal_in_every_path_parameter_is_refused(store, served, keys, bad):
    a, _, _ = lineage(store)
    (store.root.parent / "secret.txt").write_text("outside the store")
    server = served(store)
    for path in (f"/records/{bad}", f"/records/{bad}/bundle", f"/records/{bad}/lineage",
                 f"/records/{bad}/page", f"/records/{bad}/package", f"/records/{bad}/package/manifest.json",
                 f"/records/{bad}/arrays/height",
                 f"/records/{a.id}/arrays/{bad}", f"/records/{a.id}{bad}",
                 f"/records/{a.id}/arrays/height/{bad}"):
        r = server.request("GET", path, keys["read"])
        assert r.status in (400, 404), (path, r.status)
        assert b"outside the store" not in r.body and b"root:" not in r.body
        assert not r.body.startswith(b"SQLite format")


@pytest.mark.parametrize("bad", ["../../etc/passwd", "/etc/passwd", "a\x00b", "..%2Fcatalog", "design:../x",
                                 "records/design", "", 7])
def test_traversal_in_every_api_field_is_refused(store, served, keys, bad):
    a, _, _ = lineage(store)
    server = served(store)
    for route, body in (("/api/closure", {"refs": [bad]}), ("/api/bundle", {"refs": [bad]}),
                        ("/api/bundle", {"refs": [a.id], "have": [bad]}), ("/api/missing", {"ids": [bad]})):
        r = server.post_json(route, body, keys["read"])
        assert r.status in (400, 404), (route, body, r.status)
        assert "error" in r.json()


def test_window_and_listing_parameters_are_checked(store, served, keys):
    a, _, _ = lineage(store)
    server = served(store)
    for query in ("sort=id%3BDROP%20TABLE%20records", "order=sideways", "page=0", "page=x", "per=7",
                  "kind=../x", "q=%00"):
        assert server.request("GET", f"/records?{query}", keys["read"]).status == 400, query
    bad_window = f"/records/{a.id}/arrays/height?y0=1&y1=x&x0=0&x1=2"
    assert server.request("GET", bad_window, keys["read"]).status == 400
    assert server.request("GET", f"/records/{a.id}/arrays/loss", keys["read"]).status == 404  # 1-D
    assert len(store.log()) == 3


def test_bodies_over_the_limits_are_refused_before_they_are_read(store, served, keys, tmp_path):
    _, lay, _ = lineage(store)
    export_bundle(store, [lay.id], tmp_path / "b.h5")
    data = (tmp_path / "b.h5").read_bytes()
    server = served(store, max_push_bytes=len(data) - 1, max_request_bytes=100)
    r = server.request("POST", "/api/bundles", keys["write"], data)
    assert r.status == 413 and "nothing was read" in r.json()["error"]
    # a body without a declared length is counted as it streams in
    chunked = server.request("POST", "/api/bundles", keys["write"], iter([data[:1000], data[1000:]]))
    assert chunked.status == 413 and "exceeds the push limit" in chunked.json()["error"]
    assert server.post_json("/api/missing", {"ids": [lay.id] * 5}, keys["read"]).status == 413
    assert not list(store.tmp_dir.iterdir())
    assert server.request("GET", "/records", keys["read"]).status == 200
