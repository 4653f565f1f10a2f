"""openvocab (Grounding DINO + SAM + CLIP) details that the interface tests do not pin, with tiny random models."""

from __future__ import annotations

import numpy as np
from PIL import Image


def test_clip_crops_are_square_padded_not_centre_cropped(tiny_openvocab_stack) -> None:  # type: ignore[no-untyped-def]
    """A tall crop (24 x 96) with white ends and a black middle: CLIP's processor alone (shortest side -> 32,
    centre crop 32 x 32) keeps only the black middle; square-padded, the white ends reach the model."""
    _, _, emb = tiny_openvocab_stack
    img = np.zeros((96, 24, 3), np.uint8)
    img[:12] = 255
    img[-12:] = 255
    pix = emb.pixel_values([img])[0].numpy()  # (3, 32, 32), normalised
    rows = pix.mean(axis=(0, 2))
    assert rows.shape == (32,)
    # the top and bottom rows are white (the crop's ends), the middle black: all three levels are there
    assert rows[1] > rows[16] + 0.5 and rows[-2] > rows[16] + 0.5
    plain = emb.comp.processor.image_processor([Image.fromarray(img)],
                                               return_tensors="pt")["pixel_values"][0].numpy()
    assert np.ptp(plain.mean(axis=(0, 2))) < 0.5  # without the padding the ends are cut away: all black
