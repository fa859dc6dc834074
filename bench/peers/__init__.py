"""Peer benchmark (issue 9): PermWeb side by side with VTK's CPU ray caster and VolPack.

    python -m bench.peers.run [--quick] [--scenes NAME ...] [--frames N] [--no-docs]

``scenes`` builds the volumes and transfer functions, ``permweb_peer`` / ``vtk_peer`` /
``volpack_peer`` render one frame each, ``run`` interleaves them and writes the table
into docs/performance.md between the ``peers`` markers.
"""
