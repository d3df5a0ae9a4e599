"""SlotVLA: object-relation-centric tokens for vision-language-action policies.

This package's top level imports nothing heavy: the LIBERO helpers (`slotvla.libero`) must import
without torch, and the model (`slotvla.model`) without grpc or MuJoCo.
"""

__version__ = "0.1.0"
