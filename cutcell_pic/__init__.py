"""cutcell_pic: MPPIC for dense gas–solid flows on Cartesian grids cut by real geometry.

Imports flow one way: geometry → grid → cut cells (→ gas, parcels → coupling → simulation → output).
"""

from .errors import CutCellPicError, GeometryError, GridError
from .geometry import Geometry, Part, combine, empty_geometry, load_geometry, surface_geometry
from .grid import Grid
from .cutcell import (COVERED, CUT, REGULAR, CutCells, cut_cells, merge_small_cells, staircase_cells,
                      staircase_geometry)
from .boundary import (BoundaryError, Inflow, PressureOutlet, SurfaceInflow, SurfaceOutlet, Wall,
                       select_facets)
from .gas import GasProperties, GasSolver, GasState, SolverError
from .drag import DRAG_LAWS, terminal_velocity
from .stress import STRESS_MODELS, StressModel
from .particles import ParcelError, ParcelInlet, Parcels, ParticlePhase, ParticleSettings, points_in_fluid, seed_parcels
from .coupling import MPPIC, CouplingError
from .scene import Scene, Solids
from .simulation import Simulation, SimulationError

__version__ = "0.1.0"

__all__ = [
    "CutCellPicError", "GeometryError", "GridError",
    "Geometry", "Part", "combine", "empty_geometry", "load_geometry", "surface_geometry",
    "Grid", "CutCells", "cut_cells", "merge_small_cells", "staircase_cells", "staircase_geometry", "COVERED", "CUT", "REGULAR",
    "BoundaryError", "Wall", "Inflow", "PressureOutlet", "SurfaceInflow", "SurfaceOutlet", "select_facets",
    "GasProperties", "GasSolver", "GasState", "SolverError",
    "DRAG_LAWS", "terminal_velocity", "STRESS_MODELS", "StressModel",
    "ParcelError", "ParcelInlet", "Parcels", "ParticlePhase", "ParticleSettings", "points_in_fluid", "seed_parcels",
    "MPPIC", "CouplingError", "Scene", "Solids", "Simulation", "SimulationError",
]
