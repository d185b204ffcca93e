"""Datasets: many scene specs drawn from one dataset spec and rendered on Dask.

- :mod:`~facemanifold.dataset.distributions`: the distribution syntax of dataset specs;
- :mod:`~facemanifold.dataset.spec`: dataset specs (TOML), validated with field-named errors;
- :mod:`~facemanifold.dataset.sampling`: item k's seed and scene spec (pure numpy);
- :mod:`~facemanifold.dataset.engine`: rendering the items on a Dask cluster (local by
  default) into ``DIR/items/<k>/``, listed in ``DIR/index.jsonl``
  (:mod:`facemanifold.io.dataset_index`).
"""

from facemanifold.dataset.sampling import Item, draw_item, item_seed
from facemanifold.dataset.spec import DatasetSpec, load_dataset_spec, loads_dataset_spec

__all__ = ["DatasetSpec", "Item", "draw_item", "item_seed", "load_dataset_spec",
           "loads_dataset_spec"]
