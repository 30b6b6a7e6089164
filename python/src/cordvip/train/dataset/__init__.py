"""The authors' zarr dataset layout, sequence sampling and the limits normalizer."""
