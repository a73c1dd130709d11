"""flm_description: the robot description of the SRV02 flexible-link rig (data only).

Installed to ``share/flm_description``: ``urdf/flm.urdf``, ``rviz/flm.rviz`` and
``foxglove/flm_layout.json``. Find them with ``ament_index_python``'s
``get_package_share_directory('flm_description')``.
"""
