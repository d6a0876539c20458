"""viewplan: from a closed triangle mesh to an ordered set of inspection viewpoints.

The pure core: numpy, scipy, trimesh, open3d, numba.  No Prefect, Zarr or Rerun here.
"""

__version__ = "0.1.0"
