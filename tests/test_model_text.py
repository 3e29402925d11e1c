"""The frozen text encoder: the default all-MiniLM-L6-v2, and tiny BERT / CLIP folders.

python -m pytest tests/test_model_text.py -q
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from maskgrasp.text import TextEncoder, pad_token_embeddings

WORDS = ["pick", "up", "the", "red", "blue", "mug", "by", "its", "handle", "give", "me", "ball"]
PROMPTS = ["pick up the red mug by its handle", "give me the ball"]


def write_tokenizer(folder: Path) -> None:
    from transformers import BertTokenizerFast

    vocab = folder / "vocab.txt"
    vocab.write_text("\n".join(["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", *WORDS]) + "\n")
    BertTokenizerFast(vocab_file=str(vocab)).save_pretrained(str(folder))


def tiny_bert(folder: Path) -> Path:
    from transformers import BertConfig, BertModel

    folder.mkdir()
    write_tokenizer(folder)
    config = BertConfig(
        vocab_size=32,
        hidden_size=16,
        num_hidden_layers=1,
        num_attention_heads=2,
        intermediate_size=32,
        max_position_embeddings=64,
    )
    BertModel(config).save_pretrained(str(folder))
    return folder


def tiny_clip_text(folder: Path) -> Path:
    from transformers import CLIPTextConfig, CLIPTextModel

    folder.mkdir()
    write_tokenizer(folder)
    config = CLIPTextConfig(
        vocab_size=32,
        hidden_size=16,
        intermediate_size=32,
        num_hidden_layers=1,
        num_attention_heads=2,
        max_position_embeddings=64,
        eos_token_id=3,
    )
    CLIPTextModel(config).save_pretrained(str(folder))
    return folder


@pytest.mark.parametrize("builder", [tiny_bert, tiny_clip_text])
def test_tiny_local_folders(tmp_path: Path, builder) -> None:  # type: ignore[no-untyped-def]
    encoder = TextEncoder(builder(tmp_path / "model"), max_tokens=16)
    assert encoder.dim == 16
    tokens, mask = encoder.encode(PROMPTS)
    # [CLS] + 8 words + [SEP] = 10; [CLS] + 4 + [SEP] = 6: padded to the longest only.
    assert tokens.shape == (2, 10, 16)
    assert mask.sum(1).tolist() == [10.0, 6.0]
    assert torch.all(tokens[1, 6:] == 0)
    alone, _ = encoder.encode(PROMPTS[1:])
    torch.testing.assert_close(alone[0], tokens[1, :6], atol=1e-5, rtol=0)
    assert not any(p.requires_grad for p in encoder.model.parameters())


def test_default_minilm_and_cache(tmp_path: Path) -> None:
    encoder = TextEncoder()
    assert encoder.dim == 384 and encoder.name == "all-MiniLM-L6-v2"
    tokens, mask = encoder.encode(PROMPTS)
    assert tokens.shape[0] == 2 and tokens.shape[1] < 20  # not padded to 128
    assert encoder.cache_size() == 2
    again = encoder.embed_prompts([PROMPTS[0]])
    assert again[0] is encoder.embed_prompts([PROMPTS[0]])[0]  # served from the cache
    assert encoder.cache_size() == 2
    # Precomputed embeddings stand in for the model (a machine without its files).
    cache_file = tmp_path / "cache.pt"
    encoder.save_cache(cache_file)
    offline = TextEncoder(embedding_cache=cache_file)
    assert offline._model is None
    replay, replay_mask = offline.encode(PROMPTS)
    torch.testing.assert_close(replay, tokens)
    assert torch.equal(replay_mask, mask)


def test_pad_token_embeddings() -> None:
    tokens, mask = pad_token_embeddings([torch.ones(2, 3), torch.ones(4, 3)])
    assert tokens.shape == (2, 4, 3) and mask.tolist() == [[1, 1, 0, 0], [1, 1, 1, 1]]
