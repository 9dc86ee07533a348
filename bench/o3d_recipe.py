"""Open3D's multiway-registration tutorial recipe, applied to a rig's near-floor band.

A faithful transcription of the tutorial ("Multiway registration",
Open3D docs, pipelines/multiway_registration): voxel-downsample, estimate
normals, pairwise point-to-plane ICP coarse (15 voxels) then fine (1.5
voxels), information from ``get_information_matrix_from_point_clouds``, a
PoseGraph with odometry edges between consecutive cameras and uncertain
loop-closure edges for every other pair, Levenberg-Marquardt global
optimisation with ``edge_prune_threshold=0.25`` and the reference node fixed.

It is the baseline users would otherwise reach for; it lives in bench/ and
is not part of the package. To be fair it gets the same input as rigcal's
ICP stage: each camera's near-floor band points after rigcal's ground stage,
in the world frame given by the initial (levelled) poses.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from rigcal import poses


def _cloud(points: np.ndarray, voxel: float) -> o3d.geometry.PointCloud:
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pcd = pcd.voxel_down_sample(voxel)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=voxel * 2, max_nn=30))
    return pcd


def _pairwise(source, target, voxel: float):
    coarse, fine = voxel * 15, voxel * 1.5
    icp_coarse = o3d.pipelines.registration.registration_icp(
        source, target, coarse, np.identity(4), o3d.pipelines.registration.TransformationEstimationPointToPlane()
    )
    icp_fine = o3d.pipelines.registration.registration_icp(
        source, target, fine, icp_coarse.transformation, o3d.pipelines.registration.TransformationEstimationPointToPlane()
    )
    info = o3d.pipelines.registration.get_information_matrix_from_point_clouds(source, target, fine, icp_fine.transformation)
    return icp_fine.transformation, info


def multiway(world_points: dict[str, np.ndarray], reference: str, voxel: float = 0.02) -> dict[str, np.ndarray]:
    """Corrections ``world_from_world'`` per camera: refined = correction @ initial pose.

    ``world_points[name]`` are the camera's band points in the (initial) world frame.
    """
    names = list(world_points)
    clouds = [_cloud(world_points[n], voxel) for n in names]
    graph = o3d.pipelines.registration.PoseGraph()
    odometry = np.identity(4)
    graph.nodes.append(o3d.pipelines.registration.PoseGraphNode(odometry))
    for s in range(len(clouds)):
        for t in range(s + 1, len(clouds)):
            t_from_s, info = _pairwise(clouds[s], clouds[t], voxel)
            if t == s + 1:
                odometry = t_from_s @ odometry
                graph.nodes.append(o3d.pipelines.registration.PoseGraphNode(np.linalg.inv(odometry)))
                graph.edges.append(o3d.pipelines.registration.PoseGraphEdge(s, t, t_from_s, info, uncertain=False))
            else:
                graph.edges.append(o3d.pipelines.registration.PoseGraphEdge(s, t, t_from_s, info, uncertain=True))
    option = o3d.pipelines.registration.GlobalOptimizationOption(
        max_correspondence_distance=voxel * 1.5, edge_prune_threshold=0.25, reference_node=names.index(reference)
    )
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        o3d.pipelines.registration.global_optimization(
            graph,
            o3d.pipelines.registration.GlobalOptimizationLevenbergMarquardt(),
            o3d.pipelines.registration.GlobalOptimizationConvergenceCriteria(),
            option,
        )
    ref_node = np.asarray(graph.nodes[names.index(reference)].pose)
    # Node poses map each cloud into the frame of node 0; re-anchor on the reference.
    return {n: poses.invert(ref_node) @ np.asarray(graph.nodes[i].pose) for i, n in enumerate(names)}
