"""The same service on Ray Serve: ``python -m service.cluster --replicas 2 --port 8000``.

Ray's HTTP proxy hands every request to `Ingress` (one light replica, no model), which forwards
it whole through a DeploymentHandle to one of N `EngineReplica`s. Each engine replica builds the
unchanged app (service.app.create_app, so routes, middleware, admission control and
openapi.json are the same as ``python -m service``), runs its lifespan and answers the forwarded
request in-process through httpx's ASGI transport. Settings are the MASKGRASP_* environment of
the process that builds the application, passed to every replica.

- Readiness: an engine replica's constructor returns only when the app's /readyz answers 200
  (model verified, loaded, warmed up), and Ray's health check (`check_health`) asks /readyz
  again every period, so Ray sends a replica traffic only once its model is warm. A model
  folder that fails to load fails the replica's start (a few tries, then the deployment fails).
- Overload stays ours: an engine replica accepts up to `max_concurrent_inferences +
  max_queued_requests + 4` requests from Ray (our admission capacity plus room for health and
  metrics GETs), so our admission answers 503 + Retry-After before Ray's router would queue;
  Ray's caller-side queue is bounded (`max_queued_requests`) and its rejection is 503 too.
- A request whose engine replica dies (RayActorError, ActorDiedError, ActorUnavailableError)
  answers 503 `not_ready` + Retry-After from the ingress, not Ray's bare 500, so a client that
  retries 503 (maskgrasp_client) resends it to a live replica; a model failure still answers
  its own 500 `inference_failed`, which no client retries. Ray starts a replacement replica.
- Autoscaling: ``--min-replicas/--max-replicas/--target-ongoing-requests`` (Ray Serve's
  autoscaler, on ongoing requests per replica).

``service.cluster:app_builder`` is the import path for ``serve run`` and KubeRay's RayService
(deploy/rayservice.yaml). docs/scaling.md: when to use this, the settings, measured figures.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import os
import signal
import sys
import threading
import time
from types import FrameType
from typing import Any
from urllib.parse import quote

import httpx
from pydantic import BaseModel, ConfigDict, Field, model_validator
from ray import serve
from ray.exceptions import RayActorError
from ray.serve.exceptions import BackPressureError, DeploymentUnavailableError
from ray.serve.handle import DeploymentHandle
from starlette.requests import Request
from starlette.responses import Response

from service.errors import error_response
from service.settings import Settings

APP_NAME = "maskgrasp"
ENV_PREFIX = "MASKGRASP_"
# Requests beyond our admission capacity a replica still takes from Ray: /readyz, /metrics...
GET_HEADROOM = 4
logger = logging.getLogger("service.cluster")


class ClusterOptions(BaseModel):
    """How the application is laid out; unknown keys are an error (serveConfigV2 `args`)."""

    model_config = ConfigDict(extra="forbid")

    replicas: int = Field(default=2, ge=1, le=256, description="engine replicas (fixed)")
    min_replicas: int | None = Field(default=None, ge=0, description="autoscaling lower bound")
    max_replicas: int | None = Field(default=None, ge=1, description="autoscaling upper bound")
    target_ongoing_requests: float = Field(
        default=2.0, gt=0.0, description="autoscaling: ongoing requests per replica to aim for"
    )
    replica_cpus: float = Field(default=1.0, gt=0.0, description="Ray CPUs per engine replica")
    startup_timeout_s: float = Field(default=300.0, gt=0.0, description="model load + warmup")
    env: dict[str, str] = Field(
        default_factory=dict,
        description="the replicas' environment variables (default: this process's MASKGRASP_*)",
    )

    @model_validator(mode="after")
    def _bounds(self) -> ClusterOptions:
        if (self.min_replicas is None) != (self.max_replicas is None):
            raise ValueError("give both min_replicas and max_replicas, or neither")
        if self.max_replicas is not None and self.max_replicas < (self.min_replicas or 0):
            raise ValueError("max_replicas is below min_replicas")
        return self

    @property
    def autoscaling(self) -> bool:
        return self.max_replicas is not None

    def most_replicas(self) -> int:
        return self.max_replicas if self.max_replicas is not None else self.replicas

    def replica_env(self) -> dict[str, str]:
        env = dict(self.env) or {k: v for k, v in os.environ.items() if k.startswith(ENV_PREFIX)}
        # One onnxruntime thread per Ray CPU the replica holds, unless set: N replicas on one
        # machine must not each take every core.
        env.setdefault(ENV_PREFIX + "INTRA_OP_THREADS", str(max(1, round(self.replica_cpus))))
        env[ENV_PREFIX + "WORKERS"] = "1"
        env.pop(ENV_PREFIX + "REPLICA_ID", None)  # each replica names itself
        return env

    def replica_settings(self) -> Settings:
        """The Settings every replica will read (same environment), for Ray's own limits."""
        env = {k: v for k, v in self.replica_env().items() if k.startswith(ENV_PREFIX)}
        saved = {key: os.environ.get(key) for key in env}
        os.environ.update(env)  # through the environment, to parse exactly as the replicas do
        try:
            return Settings()
        finally:
            for key, value in saved.items():
                if value is None:
                    os.environ.pop(key, None)
                else:
                    os.environ[key] = value


def _replica_name() -> str:
    context = serve.get_replica_context()
    return f"{context.deployment}-{context.replica_tag}"


class EngineReplica:
    """One model, one app, answering requests that the ingress forwards."""

    async def __init__(self, startup_timeout_s: float) -> None:  # type: ignore[misc]
        # Ray Serve awaits an async constructor: the replica counts as started when it returns.
        # Ray's replica name, unique in the cluster (several replicas may share one pod).
        os.environ[ENV_PREFIX + "REPLICA_ID"] = _replica_name()
        from service.app import create_app  # here: the ingress process never loads it

        self.app = create_app(Settings())
        self._lifespan = self.app.router.lifespan_context(self.app)
        await self._lifespan.__aenter__()
        self._client = httpx.AsyncClient(
            transport=httpx.ASGITransport(app=self.app), base_url="http://replica"
        )
        await self._wait_ready(startup_timeout_s)

    async def _wait_ready(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            response = await self._client.get("/readyz")
            if response.status_code == 200:
                return
            failed = getattr(self.app.state.engine, "state", "") == "failed"
            if failed or time.monotonic() > deadline:
                raise RuntimeError(f"the model did not get ready: {response.text}")
            await asyncio.sleep(0.2)

    async def check_health(self) -> None:
        response = await self._client.get("/readyz")
        if response.status_code != 200:
            raise RuntimeError(f"/readyz answered {response.status_code}: {response.text}")

    async def forward(
        self, method: str, target: str, headers: list[tuple[bytes, bytes]], body: bytes
    ) -> tuple[int, list[tuple[bytes, bytes]], bytes]:
        """Run one HTTP request through the app; (status, raw headers, body)."""
        response = await self._client.request(method, target, headers=headers, content=body)
        return response.status_code, list(response.headers.raw), response.content

    async def __del__(self) -> None:
        # Ray calls this at a graceful stop: the lifespan waits for the inferences in flight.
        if hasattr(self, "_client"):
            await self._client.aclose()
        if hasattr(self, "_lifespan"):
            await self._lifespan.__aexit__(None, None, None)


class Ingress:
    """Ray's proxy calls this for every path; it forwards to an engine replica."""

    def __init__(self, engine: DeploymentHandle) -> None:
        self.engine = engine
        settings = Settings()
        self.max_body_bytes = settings.max_body_bytes
        self.retry_after = str(settings.retry_after_s)
        self.replica_id = _replica_name()

    def _error(self, status: int, code: str, message: str, retry: bool = False) -> Response:
        headers = {"X-Maskgrasp-Replica": self.replica_id}
        if retry:
            headers["Retry-After"] = self.retry_after
        return error_response(status, code, message, headers)

    async def _body(self, request: Request) -> bytes | None:
        """The whole body, or None once it passes the limit (checked while it streams in)."""
        declared = request.headers.get("content-length", "")
        if declared.isdigit() and int(declared) > self.max_body_bytes:
            return None
        chunks, size = [], 0
        async for chunk in request.stream():
            size += len(chunk)
            if size > self.max_body_bytes:
                return None
            chunks.append(chunk)
        return b"".join(chunks)

    async def __call__(self, request: Request) -> Response:
        body = await self._body(request)
        if body is None:
            limit = self.max_body_bytes
            return self._error(413, "payload_too_large", f"the request body is over {limit} bytes")
        # The app's own path: Ray puts the route prefix in both root_path and path.
        path, root = request.scope["path"], request.scope.get("root_path", "")
        target = quote(path[len(root) :] if root and path.startswith(root) else path) or "/"
        if request.url.query:
            target += "?" + request.url.query
        try:
            status, headers, content = await self.engine.forward.remote(
                request.method, target, list(request.headers.raw), body
            )
        except BackPressureError:
            return self._error(503, "overloaded", "every replica is busy; retry later", True)
        except (RayActorError, DeploymentUnavailableError) as error:
            logger.warning("engine replica lost during %s %s: %s", request.method, target, error)
            message = "the replica serving this request stopped; retry (another one answers)"
            return self._error(503, "not_ready", message, True)
        response = Response(content=content, status_code=status)
        # Exactly the app's headers, content-length included, less X-Request-ID: the app took
        # Ray's id from the request and Ray's proxy adds that same header to the answer.
        response.raw_headers = [(k, v) for k, v in headers if k.lower() != b"x-request-id"]
        return response


def build_application(options: ClusterOptions) -> Any:
    """The Serve application: Ingress → DeploymentHandle → EngineReplica × N."""
    settings = options.replica_settings()
    capacity = settings.max_concurrent_inferences + settings.max_queued_requests
    runtime_env = {"env_vars": options.replica_env()}
    engine_options: dict[str, Any] = {
        "ray_actor_options": {"num_cpus": options.replica_cpus, "runtime_env": runtime_env},
        "max_ongoing_requests": capacity + GET_HEADROOM,
        # Ray's caller-side queue only holds requests while a replica is being picked (every
        # replica stays below max_ongoing_requests: ours shed first), so its bound is a cap
        # for the worst case, no bigger than what our admission would hold.
        "max_queued_requests": capacity * options.most_replicas(),
        "graceful_shutdown_timeout_s": settings.graceful_shutdown_s,
        "max_constructor_retry_count": 3,
    }
    if options.autoscaling:
        engine_options["autoscaling_config"] = {
            "min_replicas": options.min_replicas,
            "initial_replicas": max(options.min_replicas or 0, 1),
            "max_replicas": options.max_replicas,
            "target_ongoing_requests": options.target_ongoing_requests,
        }
    else:
        engine_options["num_replicas"] = options.replicas
    engine = serve.deployment(**engine_options)(EngineReplica)
    # The ingress only forwards: no CPU reserved, room for every request the engines can hold.
    ingress_ongoing = options.most_replicas() * (capacity + GET_HEADROOM) + 16
    ingress = serve.deployment(
        num_replicas=1,
        ray_actor_options={"num_cpus": 0, "runtime_env": runtime_env},
        max_ongoing_requests=ingress_ongoing,
        max_queued_requests=ingress_ongoing,
        backpressure_config={"retry_after_s": settings.retry_after_s},
    )(Ingress)
    return ingress.bind(engine.bind(options.startup_timeout_s))


def app_builder(args: dict[str, Any]) -> Any:
    """``serve run service.cluster:app_builder replicas=2`` and RayService's import path."""
    return build_application(ClusterOptions.model_validate(args))


def _parse(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m service.cluster", description=__doc__)
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("--replicas", type=int, default=2, help="engine replicas (default 2)")
    parser.add_argument("--host", help="bind address (MASKGRASP_HOST, default 127.0.0.1)")
    parser.add_argument("--port", type=int, help="port (MASKGRASP_PORT, default 8000)")
    parser.add_argument("--model-dir", help="exported model folder (MASKGRASP_MODEL_DIR)")
    parser.add_argument("--min-replicas", type=int, help="autoscale from this many")
    parser.add_argument("--max-replicas", type=int, help="autoscale up to this many")
    parser.add_argument("--target-ongoing-requests", type=float, default=2.0)
    parser.add_argument("--replica-cpus", type=float, default=1.0, help="Ray CPUs per replica")
    parser.add_argument("--address", help="an existing Ray cluster (default: start one here)")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    import ray

    args = _parse(argv)
    logging.basicConfig(level="INFO", format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if args.model_dir:
        os.environ[ENV_PREFIX + "MODEL_DIR"] = args.model_dir
    settings = Settings()
    options = ClusterOptions(
        replicas=args.replicas,
        min_replicas=args.min_replicas,
        max_replicas=args.max_replicas,
        target_ongoing_requests=args.target_ongoing_requests,
        replica_cpus=args.replica_cpus,
    )
    if args.address:
        ray.init(address=args.address)
    else:
        # Ray's CPUs are a scheduling count: enough for every replica even on a small machine
        # (they then share the cores, as N uvicorn workers would).
        wanted = math.ceil(options.most_replicas() * options.replica_cpus)
        ray.init(num_cpus=max(os.cpu_count() or 1, wanted), include_dashboard=False)
    host = args.host or settings.host
    port = args.port or settings.port
    serve.start(http_options={"host": host, "port": port})
    serve.run(build_application(options), name=APP_NAME, route_prefix="/")
    logger.info("maskgrasp on Ray Serve: http://%s:%d (%s)", host, port, options)
    stop = threading.Event()

    def _stop(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    stop.wait()
    serve.shutdown()
    ray.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
