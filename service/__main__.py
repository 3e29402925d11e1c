"""Run the service: ``python -m service --host 0.0.0.0 --port 8000`` or ``maskgrasp-serve``.

Command-line options override the MASKGRASP_* environment (service/settings.py). SIGTERM is a
graceful shutdown: uvicorn stops accepting, finishes the requests in flight (up to
MASKGRASP_GRACEFUL_SHUTDOWN_S), the engine waits for its inference threads, and the process
exits 0.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
from types import FrameType

import uvicorn

from service.settings import Settings


def _exit_cleanly(signum: int, frame: FrameType | None) -> None:
    # uvicorn re-raises the signal it caught once it has shut down; end with status 0 then.
    sys.exit(0)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="maskgrasp-serve", description=__doc__.split("\n")[0])
    parser.add_argument("--host", help="bind address (MASKGRASP_HOST, default 127.0.0.1)")
    parser.add_argument("--port", type=int, help="port (MASKGRASP_PORT, default 8000)")
    parser.add_argument("--workers", type=int, help="worker processes (MASKGRASP_WORKERS)")
    parser.add_argument("--model-dir", help="exported model folder (MASKGRASP_MODEL_DIR)")
    parser.add_argument("--log-level", default=os.environ.get("MASKGRASP_LOG_LEVEL", "info"))
    args = parser.parse_args(argv)
    overrides = {"HOST": args.host, "PORT": args.port, "WORKERS": args.workers}
    overrides["MODEL_DIR"] = args.model_dir
    for name, value in overrides.items():
        if value is not None:
            # Through the environment, so every uvicorn worker process sees the same settings.
            os.environ[f"MASKGRASP_{name}"] = str(value)
    settings = Settings()
    logging.basicConfig(
        level=args.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    config = uvicorn.Config(
        "service.app:create_app_from_env",
        factory=True,
        host=settings.host,
        port=settings.port,
        workers=settings.workers,
        log_level=args.log_level,
        access_log=settings.access_log,
        timeout_graceful_shutdown=int(settings.graceful_shutdown_s),
        server_header=False,
    )
    signal.signal(signal.SIGTERM, _exit_cleanly)
    signal.signal(signal.SIGINT, _exit_cleanly)
    if settings.workers > 1:
        from uvicorn.supervisors import Multiprocess

        Multiprocess(config, sockets=[config.bind_socket()]).run()
        return 0
    uvicorn.Server(config).run()
    return 0


if __name__ == "__main__":
    sys.exit(main())
