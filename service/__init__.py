"""The maskgrasp HTTP service: FastAPI + onnxruntime on an exported model folder, no torch.

`service.app.create_app(settings)` builds the app; ``python -m service --host H --port P`` (or the
console script ``maskgrasp-serve``) runs it with uvicorn. Settings come from MASKGRASP_*
environment variables (service/settings.py). The API is documented in openapi.json.
"""
