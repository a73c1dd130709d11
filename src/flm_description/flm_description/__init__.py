"""flm_description: the robot description of the SRV02 flexible-link rig (data only).

Installed to ``share/flm_description``: ``urdf/flm.urdf``, ``rviz/flm.rviz``,
``foxglove/flm_layout.json`` and ``launch/view.launch.py`` (robot_state_publisher + rviz2).
Find them with ``ament_index_python``'s ``get_package_share_directory('flm_description')``.
"""
