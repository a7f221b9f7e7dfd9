"""Warp kernels of warpick, installed as ``warpick.kernels``, one file per job.

Kernels only: the Python wrappers that check inputs, pick the device and launch them live in the
``warpick`` modules of the pipeline stage that uses them. Import these modules after
``warpick._warp.init()`` so that ``WARP_CACHE_PATH`` is honoured.
"""
