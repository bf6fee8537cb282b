"""The dataset contract (docs/design.md §4): one parquet file per sequence with a manifest, the
output folders they are published to, and the training windows over them.

- :mod:`pinkp.dataset.schema` — parquet files, metadata and the manifest (polars)
- :mod:`pinkp.dataset.folders` — which output folders may be written, and atomic publishing
- :mod:`pinkp.dataset.windows` — :class:`~pinkp.dataset.windows.WindowDataset` over one or
  several dataset folders, normalisation statistics

The column names themselves are :mod:`pinkp.columns` (no polars), so the networks and the run
time can name columns without loading this layer.
"""
