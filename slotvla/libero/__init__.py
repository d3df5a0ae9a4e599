"""LIBERO helpers: env creation, image convention, protocol constants, scripted expert. numpy only, never torch."""
