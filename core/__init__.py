"""adl-motion core: what every layer stands on and that depends on no other package of the project.

Errors (``core.errors``), wire poses and their rotations (``core.poses``, ``core.rotations``), the
arm's fixed numbers (``core.arm``), the request documents and their one validation
(``core.requests``, ``core.scene_document``). numpy and pydantic only.
"""
