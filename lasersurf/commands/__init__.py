"""One module per sub-command; each exposes ``register(subparsers)``.

``register`` adds its parser and sets ``func`` (called with the parsed namespace, returning an
exit code). :data:`HELP` lists them, in the order of ``lasersurf --help``, with their one-line help
(here, so the help lists every command without importing them: the CLI imports the one it runs).
"""

HELP = {
    "scan": "scan an object (real rig or --simulate) into a cloud, a grid and a surface",
    "replay": "reprocess a recorded session into cloud, grid and surface",
    "merge": "register scans of one object in several poses and merge them (cloud, Poisson mesh)",
    "batch": "replay many sessions, or simulate many objects x seeds, on a Dask cluster",
    "calibrate": "calibrate the camera, the laser planes and the turntable (real rig or --simulate)",
    "fit": "fit adaptive G1 Bezier patches to a grid",
    "info": "describe a recorded session",
    "detect": "find the laser line in one frame and write an overlay image with the figures",
    "serve": "the live view in the browser: set the rig up, adjust, scan, watch the cloud grow",
    "sim-board": "serve a mock scanner board (horus-fw or FabScan) on a pseudo-terminal",
}

