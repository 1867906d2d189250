"""Text encoders for the class-embedding matrix C and open-vocabulary queries."""

from pano3d.text.encoders import TextEncoder, get_text_encoder, parse_encoder_spec

__all__ = ["TextEncoder", "get_text_encoder", "parse_encoder_spec"]
