"""The committed OpenAPI document is the app's own (`make openapi` rewrites it)."""
import json

from service.spec import DEFAULT_PATH, main, openapi_document, render


def test_committed_spec_matches_the_app():
    assert DEFAULT_PATH.is_file(), "openapi/openapi.json is missing: run `make openapi`"
    committed = json.loads(DEFAULT_PATH.read_text())
    assert committed == openapi_document(), "openapi/openapi.json is stale: run `make openapi`"


def test_spec_documents_both_request_bodies_and_every_error():
    operation = openapi_document()["paths"]["/grasp"]["post"]
    assert set(operation["requestBody"]["content"]) == {"multipart/form-data", "application/json"}
    assert {"200", "400", "401", "413", "415", "422"} <= set(operation["responses"])
    names = {p["name"] for p in operation["parameters"]}
    assert {"roi", "size", "top_k", "maps", "fx", "fy", "cx", "cy", "camera_to_base", "depth_scale"} <= names


def test_check_mode_detects_a_stale_file(tmp_path, capsys):
    stale = tmp_path / "openapi.json"
    stale.write_text("{}\n")
    assert main(["--out", str(stale), "--check"]) == 1
    assert "make openapi" in capsys.readouterr().err
    assert main(["--out", str(stale)]) == 0
    assert stale.read_text() == render(openapi_document())
    assert main(["--out", str(stale), "--check"]) == 0
