"""Grasping in simulation, to score a grasp policy by trials rather than by rectangle overlap.

pybullet is optional (pip install 'jaxgrasp[sim]') and imported only by the modules that need it
(`world`, and `benchmark` / `dataset` through it), never by `import jaxgrasp.sim` itself:

    camera    the simulated depth camera as OpenGL matrices (numpy only)
    objects   pybullet_data's random_urdfs (fixed 900/100 train/test split) and household models
    policies  oracle (ground truth), random, and a GraspDetector (numpy/OpenCV only)
    stats     Wilson intervals
    world     table, objects, camera and a free-floating parallel-jaw gripper (pybullet)
    benchmark isolated / clutter trials and their record (python -m train.simulate)
    dataset   labels checked by trials, in the Cornell layout (python -m train.make_sim_dataset)

    from jaxgrasp.sim.benchmark import BenchmarkConfig, run_benchmark
    from jaxgrasp.sim.policies import OraclePolicy
    record = run_benchmark(OraclePolicy(), BenchmarkConfig(mode="clutter", trials=20), "runs/sim")
"""
