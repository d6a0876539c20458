"""The recording's entity-path hierarchy and timeline names, in one place.

Both the loggers (`tasks.recording`) and the layouts (`rerun_blueprints.plan`)
name entities through this module, so a path changes here or nowhere.  It
imports nothing, so the blueprint layer stays free of the task layer.

Hierarchy::

    world/                              3D, part frame, mm
      part                              Mesh3D, the cleaned part (static)
      samples                           Points3D, surface samples (static)
      seeds                             Points3D, seed-face centroids (static)
      candidates/valid                  Arrows3D, origin -> optical axis (static)
      candidates/rejected/<reason>      Arrows3D per rejection reason (static)
      selected/<method>/poses           Arrows3D, the pose chosen at each selection_step
      selected/<method>/faces_added     Points3D, centroids of the faces that step adds
      selected/<method>/camera          Transform3D of the chosen pose (selection_step)
      selected/<method>/camera/image    Pinhole frustum (static)
      coverage/<method>                 Mesh3D, faces coloured by times seen (static)
      grid/occupied                     Points3D, boundary of the occupied cells (subsampled)
      grid/bounds                       Boxes3D, the grid's box
      tour/path                         LineStrips3D through every waypoint (static)
      tour/stops                        Points3D, stop positions, labelled (static)
      tour/leg                          LineStrips3D, the leg into the current stop (tour_step)
      camera                            Transform3D of the current stop (tour_step)
      camera/image                      Pinhole with the masks' intrinsics (static)
      camera/image/mask                 SegmentationImage, that stop's mask (tour_step)
      camera/view                       Pinhole with the views' intrinsics (static)
      camera/view/image                 EncodedImage, what the camera sees at that stop (tour_step)
      setups/setup_<k>/toolpath         LineStrips3D, a further setup's tool path (static)
      setups/setup_<k>/base             that setup's arm base and arm (robot_time_setup_<k>)
      setups/setup_<k>/camera           Transform3D of that setup's current stop (tour_step_setup_<k>)
      setups/setup_<k>/camera/view      Pinhole with the views' intrinsics (static)
      setups/setup_<k>/camera/view/image  EncodedImage, what the camera sees there (tour_step_setup_<k>)
      diagnosis/<reason>                Mesh3D, uncovered faces per reason (static)
      measurable                        Mesh3D, faces some valid viewpoint measures (static)
      robot/base                        Transform3D of the arm's base in the part frame (static;
                                        robot_time with a turntable)
      robot/base/table                  Boxes3D, a slab under the table plane (static)
      robot/base/arm                    LineStrips3D with radii: the arm's capsules (robot_time)
      robot/reach                       Arrows3D, reachable candidates coloured by valid configurations (static)
    plots/                              time series and bar charts
      <method>/<trace>                  Scalars (selection_step, or <method>_iteration)
      <method>/times_seen               BarChart, faces per times seen (static)
      tour/<trace>                      Scalars (tour_iteration), tour/leg_length (tour_step)
      diagnosis/area_by_reason          BarChart, mm^2 per reason (static)
      robot/reach_by_reason             BarChart, valid candidates per reach reason (static)
      robot/joints/<j>                  Scalars, joint angles in deg along the tour (robot_time)
    images/distance_matrix              Image, colour-mapped distance matrix (static)
    meta/                               facts for `viewplan audit` (TextDocuments, static)
      summary                           the run's artifacts and counts (JSON)
      stages/<stage>/<key>              one per artifact: the stage segment it came from (JSON)
"""

from __future__ import annotations

__all__ = ["Paths", "Timelines", "METHODS"]

#: selection methods, in the order the study presents them
METHODS: tuple[str, ...] = ("greedy", "weighted", "annealing", "exact")


class Timelines:
    """Timeline names."""

    #: one tick per viewpoint added by a selection method
    SELECTION_STEP = "selection_step"
    #: one tick per stop of the tour, in tour order
    TOUR_STEP = "tour_step"
    #: one tick per iteration of the tour solver
    TOUR_ITERATION = "tour_iteration"
    #: the robot cell's program time, seconds (duration)
    ROBOT_TIME = "robot_time"

    @staticmethod
    def iteration(method: str) -> str:
        """Per-iteration (or per-evaluation) timeline of one selection method's solver."""
        return f"{method}_iteration"

    @staticmethod
    def setup_step(setup: int) -> str:
        """One tick per stop of a further setup's program, in its order: ``tour_step_setup_<k>``."""
        return f"tour_step_setup_{int(setup)}"

    @staticmethod
    def robot_setup_time(setup: int) -> str:
        """Program time (s) of setup ``setup`` (1-based): ``ROBOT_TIME`` for the first, ``robot_time_setup_<k>``
        for a further one (each program on a timeline of its own, from 0 s)."""
        return Timelines.ROBOT_TIME if setup <= 1 else f"robot_time_setup_{int(setup)}"


class Paths:
    """Entity paths of a viewplan recording (see the module docstring for the tree)."""

    WORLD = "world"
    PART = "world/part"
    SAMPLES = "world/samples"
    SEEDS = "world/seeds"
    CANDIDATES = "world/candidates"
    CANDIDATES_VALID = "world/candidates/valid"
    CANDIDATES_REJECTED = "world/candidates/rejected"
    SELECTED = "world/selected"
    COVERAGE = "world/coverage"
    GRID = "world/grid"
    GRID_OCCUPIED = "world/grid/occupied"
    GRID_BOUNDS = "world/grid/bounds"
    TOUR = "world/tour"
    TOUR_PATH = "world/tour/path"
    TOUR_STOPS = "world/tour/stops"
    TOUR_LEG = "world/tour/leg"
    CAMERA = "world/camera"
    CAMERA_IMAGE = "world/camera/image"
    CAMERA_MASK = "world/camera/image/mask"
    CAMERA_VIEW = "world/camera/view"
    CAMERA_VIEW_IMAGE = "world/camera/view/image"
    DIAGNOSIS = "world/diagnosis"
    PLOTS = "plots"
    TOUR_PLOTS = "plots/tour"
    DIAGNOSIS_PLOT = "plots/diagnosis/area_by_reason"
    IMAGES = "images"
    DISTANCE_MATRIX = "images/distance_matrix"
    MEASURABLE = "world/measurable"
    ROBOT = "world/robot"
    ROBOT_BASE = "world/robot/base"
    ROBOT_TABLE = "world/robot/base/table"
    ROBOT_REACH = "world/robot/reach"
    ROBOT_ARM = "world/robot/base/arm"
    ROBOT_PLOTS = "plots/robot"
    ROBOT_REACH_PLOT = "plots/robot/reach_by_reason"
    ROBOT_JOINTS = "plots/robot/joints"
    SETUPS = "world/setups"
    META = "meta"
    META_SUMMARY = "meta/summary"
    META_STAGES = "meta/stages"

    @staticmethod
    def rejected(reason: str) -> str:
        """Candidates dropped for one reason (a slug such as ``collision``)."""
        return f"{Paths.CANDIDATES_REJECTED}/{reason}"

    @staticmethod
    def selected(method: str) -> str:
        return f"{Paths.SELECTED}/{method}"

    @staticmethod
    def selected_poses(method: str) -> str:
        return f"{Paths.SELECTED}/{method}/poses"

    @staticmethod
    def faces_added(method: str) -> str:
        return f"{Paths.SELECTED}/{method}/faces_added"

    @staticmethod
    def selected_camera(method: str) -> str:
        return f"{Paths.SELECTED}/{method}/camera"

    @staticmethod
    def selected_image(method: str) -> str:
        return f"{Paths.SELECTED}/{method}/camera/image"

    @staticmethod
    def coverage(method: str) -> str:
        return f"{Paths.COVERAGE}/{method}"

    @staticmethod
    def plots(method: str) -> str:
        """Folder of one method's plots."""
        return f"{Paths.PLOTS}/{method}"

    @staticmethod
    def plot(method: str, series: str) -> str:
        """One series of a method (``area_added``, ``missing_area``, ``cost``, ...)."""
        return f"{Paths.PLOTS}/{method}/{series}"

    @staticmethod
    def times_seen(method: str) -> str:
        return f"{Paths.PLOTS}/{method}/times_seen"

    @staticmethod
    def tour_plot(series: str) -> str:
        """One series of the tour (``best_length``, ``leg_length``, ...)."""
        return f"{Paths.TOUR_PLOTS}/{series}"

    @staticmethod
    def stage_meta(stage: str, key: str) -> str:
        """The document of one artifact's recording segment (stage, key, content hash, process)."""
        return f"{Paths.META_STAGES}/{stage}/{key}"

    @staticmethod
    def setup_toolpath(setup: int) -> str:
        """A further setup's Cartesian tool path (part frame, static): ``world/setups/setup_<k>/toolpath``."""
        return f"{Paths.SETUPS}/setup_{int(setup)}/toolpath"

    @staticmethod
    def setup_camera(setup: int) -> str:
        """A further setup's camera at its current stop (part frame): ``world/setups/setup_<k>/camera``."""
        return f"{Paths.SETUPS}/setup_{int(setup)}/camera"

    @staticmethod
    def setup_camera_view(setup: int) -> str:
        """Its Pinhole with the views' intrinsics: ``world/setups/setup_<k>/camera/view``."""
        return f"{Paths.setup_camera(setup)}/view"

    @staticmethod
    def setup_camera_view_image(setup: int) -> str:
        """What its camera sees at the current stop: ``world/setups/setup_<k>/camera/view/image``."""
        return f"{Paths.setup_camera_view(setup)}/image"

    @staticmethod
    def robot_setup_base(setup: int) -> str:
        """The robot's base in setup ``setup`` (1-based): the first setup's is ``ROBOT_BASE``, a further one's
        ``world/setups/setup_<k>/base`` (its own subtree: the part is the world, the arm stands elsewhere)."""
        return Paths.ROBOT_BASE if setup <= 1 else f"{Paths.SETUPS}/setup_{setup}/base"

    @staticmethod
    def robot_setup_joint(setup: int, j: int) -> str:
        """Joint ``j`` (0-based) of setup ``setup``'s program, deg: ``robot_joint(j)`` for the first setup."""
        return Paths.robot_joint(j) if setup <= 1 else f"plots/robot/setup_{setup}/joints/q{j + 1}"

    @staticmethod
    def robot_joint(j: int) -> str:
        """One joint's angle along the robot program (deg)."""
        return f"{Paths.ROBOT_JOINTS}/q{j + 1}"

    @staticmethod
    def diagnosis(reason: str) -> str:
        """Uncovered faces for one reason (a slug such as ``occluded``)."""
        return f"{Paths.DIAGNOSIS}/{reason}"
