"""Export a trained grasp network and its text encoder to an ONNX model folder.

The folder layout is the contract in docs/interfaces.md ("Exported model folder"): two grasp
graphs (image_encoder.onnx, grasp_decoder.onnx) so several prompts share one image encoding,
the text encoder with its tokenizer, and card.json. Run ``python -m export --help``.
"""

from export.pipeline import ExportOptions, export_model_folder

__all__ = ["ExportOptions", "export_model_folder"]
