"""Cycles' render settings: every default that would bias, clamp, filter or adapt the budget set
to what an unbiased, box-filtered path tracer with a fixed per-pixel budget needs, and the
algorithm's own options on top. Measured with bpy 4.5.17 (docs/cycles.md)."""

from __future__ import annotations

from typing import Any

from lterror.render.cycles.options import SAMPLERS, bounces, sample_window

#: per-kind bounce limits, each set to the total (Cycles' defaults cut diffuse paths at 4 bounces)
BOUNCE_KEYS = ("max_bounces", "diffuse_bounces", "glossy_bounces", "transmission_bounces", "volume_bounces",
               "transparent_max_bounces")


def configure(bpy, settings: dict[str, Any], *, max_depth: int, threads: int,
              resolution: tuple[int, int] | None) -> dict[str, Any]:
    """Set the current scene's render settings; returns what was set (for the runs' record)."""
    sc = bpy.context.scene
    r, c = sc.render, sc.cycles
    r.engine = "CYCLES"  # the factory default is EEVEE
    c.device = "CPU"
    r.threads_mode = "FIXED"
    r.threads = int(threads)
    if resolution is not None:
        r.resolution_x, r.resolution_y = int(resolution[0]), int(resolution[1])
    r.resolution_percentage = 100
    r.pixel_aspect_x = r.pixel_aspect_y = 1.0
    r.use_border = False
    r.use_motion_blur = False
    r.film_transparent = False
    r.dither_intensity = 0.0
    r.use_persistent_data = bool(settings["persistent_data"])
    # linear output; the view transform is not applied to EXR files, set anyway
    sc.view_settings.view_transform = "Standard"
    sc.view_settings.look = "None"
    sc.view_settings.exposure = 0.0
    sc.view_settings.gamma = 1.0
    c.film_exposure = 1.0
    c.pixel_filter_type = "BOX"  # one pixel whatever filter_width says
    c.use_adaptive_sampling = False  # on by default: it changes the budget per pixel
    c.use_denoising = settings["denoise"] == "oidn"
    if c.use_denoising:
        c.denoiser = "OPENIMAGEDENOISE"
        c.denoising_input_passes = "RGB_ALBEDO_NORMAL"
        c.denoising_prefilter = "ACCURATE"
        c.denoising_use_gpu = False
    c.sample_clamp_direct = 0.0
    c.sample_clamp_indirect = 0.0  # default 10
    c.blur_glossy = float(settings["blur_glossy"])  # default 1
    c.caustics_reflective = bool(settings["caustics_reflective"])
    c.caustics_refractive = bool(settings["caustics_refractive"])
    c.use_fast_gi = False
    c.scrambling_distance = 1.0  # below 1 the pixels share samples (correlated errors)
    c.use_auto_tile = False
    c.use_animated_seed = False
    c.use_layer_samples = "IGNORE"
    c.sampling_pattern = SAMPLERS[settings["sampler"]]
    c.use_light_tree = bool(settings["light_tree"])
    c.use_guiding = bool(settings["guiding"])
    if c.use_guiding:
        c.use_surface_guiding = True
        c.use_deterministic_guiding = True  # the same seed gives the same image
        c.guiding_training_samples = int(settings["guiding_training_samples"])
    n = bounces(max_depth)
    for key in BOUNCE_KEYS:
        setattr(c, key, n)
    img = r.image_settings
    img.file_format = "OPEN_EXR"
    img.color_depth = "32"
    img.exr_codec = "NONE"
    img.color_mode = "RGB"
    return {"bounces": n, "sampling_pattern": c.sampling_pattern}


def set_run(bpy, *, seed: int, spp: int) -> None:
    """The seed and the sample window of one run (:func:`~lterror.render.cycles.options.sample_window`).

    The scene is tagged for an update: with persistent data, Cycles does not see a changed seed or
    sample count set from Python otherwise, and renders the previous run's image again (measured).
    """
    sc = bpy.context.scene
    c = sc.cycles
    c.seed = int(seed)
    for key, value in sample_window(spp).items():
        setattr(c, key, value)
    sc.update_tag()
