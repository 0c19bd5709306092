"""The REST demo app with the real tiny predictors (FastAPI TestClient runs its lifespan: warm-up, drain)."""

from __future__ import annotations

import base64
import io
import json

import pytest
from fastapi.testclient import TestClient
from google.protobuf import json_format
from PIL import Image

from clients.rest_client import RestClient, RestError
from service.predictor import Predictor
from service.rest_app import create_app, load_demo_scenes
from service.settings import Settings
from tests.integration.service_helpers import future_for, make_bundles, make_scene

pytestmark = pytest.mark.integration


def scene_json(seed: int, **kw) -> dict:
    return json_format.MessageToDict(make_scene(seed, **kw), preserving_proto_field_name=True)


@pytest.fixture(scope="module")
def app_client(tmp_path_factory):
    from model.image.bundle import load_image_bundle
    from model.trajectory.bundle import load_bundle

    root = tmp_path_factory.mktemp("rest")
    traj, img = make_bundles(root)
    scenes_file = root / "scenes.json"
    scenes_file.write_text(json.dumps([{"title": "synthetic 1", "request": {"scene": scene_json(1)}}]))
    settings = Settings(enable_rest=True, enable_grpc=False)
    predictor = Predictor(settings, load_bundle(traj), load_image_bundle(img))
    app = create_app(predictor, None, load_demo_scenes(scenes_file))
    with TestClient(app) as tc:
        yield tc


def test_health_ready_info_and_page(app_client):
    assert app_client.get("/healthz").json() == {"status": "alive"}
    assert app_client.get("/readyz").status_code == 200
    info = app_client.get("/v1/trajectory/info").json()
    assert info["loaded"] and info["num_modes"] == 6 and info["model"]["bundle_hash"]
    assert len(app_client.get("/v1/image/info").json()["attribute_names"]) == 40
    page = app_client.get("/")
    assert page.status_code == 200 and "Sample faces" in page.text and "/v1/trajectory/predict" in page.text
    assert "/v1/trajectory/predict" in app_client.get("/openapi.json").json()["paths"]


def test_predict_reconstruct_and_images_mirror_grpc(app_client):
    rc = RestClient("http://testserver", transport=app_client._transport)
    scene = scene_json(2)
    resp = rc.predict(scene)
    assert [a["agent_id"] for a in resp["agents"]] == ["a0", "a1", "a2", "a3"]
    assert len(resp["agents"][0]["modes"]) == 6 and len(resp["agents"][0]["modes"][0]["points"]) == 30
    assert sum(m["probability"] for m in resp["agents"][0]["modes"]) == pytest.approx(1.0, abs=1e-6)
    assert resp == {**rc.predict(scene), "timing": resp["timing"]}  # deterministic (timings aside)
    futures = [json_format.MessageToDict(future_for(a), preserving_proto_field_name=True)
               for a in make_scene(2).agents]
    rec = rc.reconstruct(scene, futures)
    assert rec["mean_metrics"]["min_ade_m"] >= 0 and len(rec["agents"]) == 4
    pngs = rc.sample_images(["Eyeglasses"], num_samples=2, method="cxp", seed=1)
    assert len(pngs) == 2 and Image.open(io.BytesIO(pngs[0])).size == (64, 64)
    assert Image.open(io.BytesIO(rc.reconstruct_image(pngs[0], ["Eyeglasses"]))).size == (64, 64)
    demo = app_client.get("/v1/demo/scenes/0").json()
    assert demo["request"]["scene"]["scene_id"] == "scene-1" and len(demo["polylines"]) == 6


def test_bad_input_is_422_naming_the_field(app_client):
    rc = RestClient("http://testserver", transport=app_client._transport)
    scene = scene_json(3)
    scene["agents"][0]["states"][1]["x_m"] = float("nan")
    body = json.dumps({"scene": scene}, allow_nan=True)
    r = app_client.post("/v1/trajectory/predict", content=body, headers={"content-type": "application/json"})
    assert r.status_code == 422 and "x_m" in json.dumps(r.json())
    scene = scene_json(3)
    scene["map"] = {"map_id": "nowhere"}
    with pytest.raises(RestError) as err:
        rc.predict(scene)
    assert err.value.status == 422 and "scene.map.map_id" in str(err.value.detail)
    scene = scene_json(3)
    scene["agents"][2]["agent_type"] = "spaceship"
    with pytest.raises(RestError) as err:
        rc.predict(scene)
    assert "scene.agents[2].agent_type" in str(err.value.detail)
    with pytest.raises(RestError) as err:
        rc.sample_images(["Nope"])
    assert err.value.status == 422 and "names.names[0]" in str(err.value.detail)
    bad_png = {"image": base64.b64encode(b"not an image").decode(), "names": {"names": []}}
    r = app_client.post("/v1/image/reconstruct", json=bad_png)
    assert r.status_code == 422 and r.json()["field"] == "image"
    r = app_client.post("/v1/trajectory/predict", json={"scene": {"agents": "many"}})
    assert r.status_code == 422
    r = app_client.get("/v1/demo/scenes/5")
    assert r.status_code == 422 and r.json()["field"] == "index"


def test_metrics_endpoint(app_client):
    app_client.post("/v1/trajectory/predict", json={"scene": scene_json(4)})
    text = app_client.get("/metrics").text
    assert 'transport="rest"' in text and "cuae_batch_size_bucket" in text and "cuae_dropped_total" in text
