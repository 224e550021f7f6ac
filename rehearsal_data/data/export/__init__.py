"""Taking a dataset elsewhere: one version as a Parquet file, or as a local Minari dataset.

Both exports read one version of a :class:`~rehearsal_data.data.store.TransitionStore`
and write something new; neither ever overwrites or rewrites anything.

- :func:`export_parquet` writes the version's rows with the store's own columns
  (``episode_id, step, obs, action, reward, next_obs, terminated, truncated, source``,
  and ``info`` when the version kept infos) to one Parquet file, written under a
  temporary name and linked into place, so the file appears whole or not at all. The
  dataset's spaces and env id ride along in the file's key-value metadata. ``rehearsal
  ingest FILE.parquet`` reads it back as the same transitions.
- :func:`export_minari` writes a Minari dataset under ``MINARI_DATASETS_PATH`` with
  Minari's own :func:`minari.create_dataset_from_buffers`. A stored episode becomes a
  Minari episode of T steps and T+1 observations (``obs[0..T-1]`` then
  ``next_obs[T-1]``). Where an episode's observations do not follow on
  (``next_obs[t] != obs[t+1]``, or its steps skip), the T+1 layout cannot hold it, so
  it is split there into several Minari episodes: every transition is kept exactly, and
  no flag is invented (a piece ends with the flags its last transition had). ``rehearsal
  ingest minari:ID`` reads the transitions back.

Example:
    >>> from rehearsal_data.data.export import export_parquet
    >>> export_parquet("data/pendulum@1", "pendulum-v1.parquet").transitions
    1000
"""

from __future__ import annotations

from rehearsal_data.data.export.common import ExportResult
from rehearsal_data.data.export.to_minari import export_minari
from rehearsal_data.data.export.to_parquet import export_parquet
from rehearsal_data.data.schema import PARQUET_META_KEY

__all__ = ["PARQUET_META_KEY", "ExportResult", "export_minari", "export_parquet"]
