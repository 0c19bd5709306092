"""REST client of the demo app (httpx), the same surface as the gRPC client but JSON dicts in and out."""

from __future__ import annotations

import base64
from collections.abc import Sequence
from typing import Any

import httpx


class RestError(RuntimeError):
    def __init__(self, status: int, detail: Any):
        super().__init__(f"HTTP {status}: {detail}")
        self.status = status
        self.detail = detail


class RestClient:
    """`with RestClient("http://127.0.0.1:8080") as c: c.predict(scene_json)`."""

    def __init__(self, base_url: str, timeout_s: float = 10.0, transport: httpx.BaseTransport | None = None):
        self.http = httpx.Client(base_url=base_url, timeout=timeout_s, transport=transport)

    def __enter__(self) -> RestClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.http.close()

    def _json(self, resp: httpx.Response) -> Any:
        body = resp.json()
        if resp.status_code >= 400:
            raise RestError(resp.status_code, body.get("detail", body) if isinstance(body, dict) else body)
        return body

    def ready(self) -> bool:
        return self.http.get("/readyz").status_code == 200

    def model_info(self, domain: str = "trajectory") -> dict:
        return self._json(self.http.get(f"/v1/{domain}/info"))

    def predict(self, scene: dict, timeout_ms: float | None = None) -> dict:
        headers = {"x-timeout-ms": str(timeout_ms)} if timeout_ms else {}
        return self._json(self.http.post("/v1/trajectory/predict", json={"scene": scene}, headers=headers))

    def reconstruct(self, scene: dict, futures: list[dict]) -> dict:
        return self._json(self.http.post("/v1/trajectory/reconstruct", json={"scene": scene, "futures": futures}))

    def sample_images(self, names: Sequence[str], num_samples: int = 4, method: str = "", seed: int = 0
                      ) -> list[bytes]:
        body = {"names": {"names": list(names)}, "num_samples": num_samples, "method": method, "seed": seed}
        resp = self._json(self.http.post("/v1/image/predict", json=body))
        return [base64.b64decode(b) for b in resp["images_png"]]

    def reconstruct_image(self, image: bytes, names: Sequence[str]) -> bytes:
        body = {"image": base64.b64encode(image).decode(), "names": {"names": list(names)}}
        return base64.b64decode(self._json(self.http.post("/v1/image/reconstruct", json=body))["image_png"])
