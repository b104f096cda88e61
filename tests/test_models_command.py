"""`appliance models`: the catalogue, listing and verifying as the daemon finds models, and fetch.

Downloads go to a local HTTP server on 127.0.0.1 serving a small fake file with a test-only
catalogue entry; nothing here reaches the internet.
"""

from __future__ import annotations

import hashlib
import http.server
import json
import threading
from pathlib import Path

import pytest
from conftest import need_shared

from appliance import models_catalog as mc
from appliance.cli import main
from appliance.devkit import free_port

PAYLOAD = b"not really an onnx model, but the checksum is what counts\n" * 50
FAKE = "tiny-test.onnx"


def fake_entry(url: str | None = None, payload: bytes = PAYLOAD) -> mc.CatalogModel:
    return mc.CatalogModel(
        name=FAKE,
        role="detector",
        what="a test file",
        upstream="-",
        conversion="-",
        licence="Apache-2.0",
        sha256=hashlib.sha256(payload).hexdigest(),
        size=len(payload),
        url=url,
        published="the test's own server",
    )


@pytest.fixture(autouse=True)
def clean_env(monkeypatch):
    """No stray configuration or model folder from the caller's environment."""
    monkeypatch.delenv("APPLIANCE_CONFIG", raising=False)
    monkeypatch.delenv("APPLIANCE_MODELS", raising=False)


@pytest.fixture
def server(tmp_path):
    """(base URL, served folder, request paths seen) of an HTTP server on 127.0.0.1."""
    root = tmp_path / "served"
    root.mkdir()
    seen: list[str] = []

    class Handler(http.server.SimpleHTTPRequestHandler):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, directory=str(root), **kwargs)

        def do_GET(self):
            seen.append(self.path)
            super().do_GET()

        def log_message(self, *args):
            pass

    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{httpd.server_address[1]}", root, seen
    finally:
        httpd.shutdown()
        httpd.server_close()
        thread.join(5)


@pytest.fixture
def catalogue(monkeypatch):
    """Replace the catalogue with the given entries (the real ones kept unless told)."""

    def use(*entries: mc.CatalogModel, keep_real: bool = True) -> None:
        base = dict(mc.CATALOGUE) if keep_real else {}
        monkeypatch.setattr(mc, "CATALOGUE", {**base, **{e.name: e for e in entries}})

    return use


def write_config(path: Path, models_dir: Path | None = None, detector: str = FAKE, reid: bool = False) -> str:
    lines = [f'models_dir = "{models_dir}"'] if models_dir else []
    lines += ["[detector]", f'model = "{detector}"', "[reid]", f"enabled = {'true' if reid else 'false'}"]
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def listing(capsys, *argv: str) -> tuple[int, dict, str]:
    rc = main(["models", *argv, "--json"])
    cap = capsys.readouterr()
    return rc, json.loads(cap.out), cap.err


# --- the catalogue --------------------------------------------------------------------------------


def test_catalogue_names_what_the_config_uses():
    from appliance.config import ApplianceConfig

    cfg = ApplianceConfig()
    assert cfg.detector.model in mc.CATALOGUE and cfg.reid.model in mc.CATALOGUE
    assert set(mc.CATALOGUE) == {
        "yolox_nano_416.onnx",
        "person-reidentification-retail-0288.onnx",
        "person-reidentification-retail-0287.onnx",
    }
    for e in mc.CATALOGUE.values():
        assert len(e.sha256) == 64 and int(e.sha256, 16) >= 0
        assert e.licence == "Apache-2.0" and e.size > 0 and e.upstream.startswith("https://github.com/")
        assert e.url is None or e.url.startswith("https://"), "a direct link is https or absent"
        assert e.published
    assert mc.lookup("yolox_nano_416") is mc.CATALOGUE["yolox_nano_416.onnx"]


def test_real_models_match_the_catalogue(capsys):
    models = need_shared("models")
    for e in mc.CATALOGUE.values():
        f = models / e.name
        assert f.is_file(), f"{f} is missing from the shared folder"
        assert mc.sha256_of(f) == e.sha256, f"{f}: checksum differs from the catalogue"
        assert f.stat().st_size == e.size, f"{f}: size differs from the catalogue"
    rc, out, err = listing(capsys)
    assert rc == 0, err
    assert out["ok"] is True
    got = {m["name"]: m for m in out["models"]}
    assert set(got) == set(mc.CATALOGUE)
    for name, m in got.items():
        assert m["state"] == "ok" and m["sha256_ok"] is True
        assert Path(m["path"]).resolve() == (models / name).resolve()
    assert got["yolox_nano_416.onnx"]["needed"] and got["person-reidentification-retail-0288.onnx"]["needed"]
    assert not got["person-reidentification-retail-0287.onnx"]["needed"]
    assert main(["models", "verify"]) == 0
    text_rc = main(["models"])
    text = capsys.readouterr().out
    assert text_rc == 0
    assert "yolox_nano_416.onnx: ok" in text and mc.CATALOGUE["yolox_nano_416.onnx"].url in text
    assert "github.com/PINTO0309/PINTO_model_zoo" in text


# --- listing and verifying -------------------------------------------------------------------------


def test_missing_models_are_reported_and_fail(tmp_path, monkeypatch, capsys):
    empty = tmp_path / "no-shared"
    (empty / "models").mkdir(parents=True)
    monkeypatch.setenv("APPLIANCE_SHARED", str(empty))
    rc, out, err = listing(capsys)
    assert rc == 1 and out["ok"] is False
    states = {m["name"]: (m["state"], m["path"]) for m in out["models"]}
    assert states["yolox_nano_416.onnx"] == ("missing", None)
    assert "error: yolox_nano_416.onnx is missing" in err
    assert "person-reidentification-retail-0288.onnx is missing" in err and "--url URL" in err
    assert "0287" not in err, "a model not in use is listed as missing, not a failure"
    assert main(["models"]) == 1
    assert "yolox_nano_416.onnx: missing" in capsys.readouterr().out


def test_verify_names_a_file_whose_checksum_is_wrong(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("APPLIANCE_SHARED", str(tmp_path / "no-shared"))
    mine = tmp_path / "models"
    mine.mkdir()
    bad = mine / "person-reidentification-retail-0287.onnx"
    bad.write_bytes(b"truncated")
    monkeypatch.setenv("APPLIANCE_MODELS", str(mine))
    rc = main(["models", "verify", "person-reidentification-retail-0287"])
    cap = capsys.readouterr()
    assert rc == 1
    assert f"error: {bad}: sha256 {hashlib.sha256(b'truncated').hexdigest()}, expected {mc.CATALOGUE[bad.name].sha256}" in cap.err
    assert "CHECKSUM MISMATCH" in cap.out
    # a corrupt file fails the listing even for a model not in use
    assert main(["models"]) == 1


def test_found_where_the_daemon_looks_config_then_env_then_shared(tmp_path, monkeypatch, capsys, catalogue):
    catalogue(fake_entry())
    monkeypatch.setenv("APPLIANCE_SHARED", str(tmp_path / "no-shared"))
    first, second = tmp_path / "first", tmp_path / "second"
    first.mkdir()
    second.mkdir()
    (first / FAKE).write_bytes(PAYLOAD)
    (second / FAKE).write_bytes(b"an older, different file")
    monkeypatch.setenv("APPLIANCE_MODELS", str(second))
    cfg = write_config(tmp_path / "a.toml", models_dir=first)
    rc, out, err = listing(capsys, "--config", cfg)
    m = {x["name"]: x for x in out["models"]}[FAKE]
    assert rc == 0, err
    assert m["path"] == str(first / FAKE) and m["state"] == "ok" and m["needed"] and m["role"] == "detector"
    assert out["search_dirs"][:2] == [str(first), str(second)]
    (first / FAKE).unlink()
    rc, out, err = listing(capsys, "list", "--config", cfg)
    m = {x["name"]: x for x in out["models"]}[FAKE]
    assert rc == 1 and m["path"] == str(second / FAKE) and m["state"] == "CHECKSUM MISMATCH"
    assert f"error: {second / FAKE}: sha256" in err


def test_a_configured_model_outside_the_catalogue_is_listed_without_a_checksum(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("APPLIANCE_SHARED", str(tmp_path / "no-shared"))
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "yolov8n.onnx").write_bytes(b"x")
    cfg = write_config(tmp_path / "a.toml", models_dir=tmp_path / "m", detector="yolov8n.onnx")
    rc, out, err = listing(capsys, "--config", cfg)
    m = {x["name"]: x for x in out["models"]}["yolov8n.onnx"]
    assert rc == 0, err
    assert m["needed"] and m["sha256_ok"] is None and m["state"].startswith("found (not catalogued")
    assert not {x["name"]: x for x in out["models"]}["yolox_nano_416.onnx"]["needed"]


# --- fetch -----------------------------------------------------------------------------------------


def test_fetch_downloads_checks_and_moves_into_place(tmp_path, server, catalogue, capsys):
    base, root, seen = server
    (root / "tiny.bin").write_bytes(PAYLOAD)
    catalogue(fake_entry(url=f"{base}/tiny.bin"))
    target = tmp_path / "models" / "new"
    assert main(["models", "fetch", "tiny-test", "--dir", str(target)]) == 0
    assert "downloaded to" in capsys.readouterr().out
    assert (target / FAKE).read_bytes() == PAYLOAD
    assert sorted(p.name for p in target.iterdir()) == [FAKE], "a temporary file was left behind"
    assert seen == ["/tiny.bin"]
    # a valid file already there is not downloaded again
    assert main(["models", "fetch", FAKE, "--dir", str(target)]) == 0
    assert "already present" in capsys.readouterr().out
    assert seen == ["/tiny.bin"]


def test_fetch_url_overrides_the_catalogue(tmp_path, server, catalogue):
    base, root, seen = server
    (root / "mirror.onnx").write_bytes(PAYLOAD)
    catalogue(fake_entry(url=None))
    assert main(["models", "fetch", FAKE, "--dir", str(tmp_path), "--url", f"{base}/mirror.onnx"]) == 0
    assert (tmp_path / FAKE).read_bytes() == PAYLOAD and seen == ["/mirror.onnx"]


def test_wrong_checksum_is_refused_and_nothing_is_written(tmp_path, server, catalogue, capsys):
    base, root, _ = server
    (root / "tiny.bin").write_bytes(PAYLOAD[:-1] + b"?")
    catalogue(fake_entry(url=f"{base}/tiny.bin"))
    target = tmp_path / "models"
    target.mkdir()
    assert main(["models", "fetch", FAKE, "--dir", str(target)]) == 2
    err = capsys.readouterr().err
    assert "error:" in err and "sha256" in err and "refused, nothing written" in err
    assert list(target.iterdir()) == []
    # a folder that fetch had to create is gone again, and an older file in place is untouched
    assert main(["models", "fetch", FAKE, "--dir", str(tmp_path / "a" / "b")]) == 2
    assert not (tmp_path / "a").exists()
    (target / FAKE).write_bytes(b"old")
    assert main(["models", "fetch", FAKE, "--dir", str(target)]) == 2
    assert [p.name for p in target.iterdir()] == [FAKE] and (target / FAKE).read_bytes() == b"old"


def test_an_oversized_answer_is_refused(tmp_path, server, catalogue, capsys):
    base, root, _ = server
    (root / "big.bin").write_bytes(PAYLOAD * 3)
    catalogue(fake_entry(url=f"{base}/big.bin"))
    assert main(["models", "fetch", FAKE, "--dir", str(tmp_path / "m")]) == 2
    assert "more than the expected" in capsys.readouterr().err
    assert not (tmp_path / "m").exists()


def test_unreachable_or_absent_url_is_a_clear_error(tmp_path, server, catalogue, capsys):
    base, _, _ = server
    port = free_port()  # a port nothing listens on
    catalogue(fake_entry())
    target = tmp_path / "m"
    target.mkdir()
    assert main(["models", "fetch", FAKE, "--dir", str(target), "--url", f"http://127.0.0.1:{port}/x.onnx"]) == 2
    err = capsys.readouterr().err
    assert f"error: cannot download {FAKE} from http://127.0.0.1:{port}/x.onnx:" in err and "nothing written" in err
    assert main(["models", "fetch", FAKE, "--dir", str(target), "--url", f"{base}/absent.onnx"]) == 2
    assert "HTTP Error 404" in capsys.readouterr().err
    assert main(["models", "fetch", FAKE, "--dir", str(target), "--url", "ftp://127.0.0.1/x"]) == 2
    assert "only http, https, file URLs" in capsys.readouterr().err
    assert list(target.iterdir()) == []


def test_fetch_without_a_direct_link_asks_for_url(tmp_path, capsys):
    assert main(["models", "fetch", "person-reidentification-retail-0288.onnx", "--dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "no confirmed direct download" in err and "--url" in err and "PINTO_model_zoo" in err
    assert list(tmp_path.iterdir()) == []


def test_fetch_target_defaults_to_the_models_folder_never_shared(tmp_path, monkeypatch, server, catalogue, capsys):
    base, root, _ = server
    (root / "tiny.bin").write_bytes(PAYLOAD)
    catalogue(fake_entry(url=f"{base}/tiny.bin"))
    assert main(["models", "fetch", FAKE]) == 2
    assert "give --dir DIR" in capsys.readouterr().err
    monkeypatch.setenv("APPLIANCE_MODELS", str(tmp_path / "env"))
    assert main(["models", "fetch", FAKE]) == 0
    assert (tmp_path / "env" / FAKE).read_bytes() == PAYLOAD


def test_unknown_model_name(capsys):
    assert main(["models", "fetch", "nope"]) == 2
    assert "no catalogued model 'nope'; known: yolox_nano_416.onnx" in capsys.readouterr().err
