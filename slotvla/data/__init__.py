"""LIBERO+ data: scripted demonstrations, their annotation, the training dataset and its statistics."""
