"""Synthetic RGB-D tabletop scenes with ground-truth grasps, in Cornell's and Jacquard's formats.

``generate_scene(SceneConfig(...), seed) -> Scene`` renders one scene in memory;
``generate_dataset(out, n, seed, fmt)`` writes many (also ``python -m training.synthetic``).
See the README, "Synthetic scenes".
"""
from training.synthetic.dataset import generate_dataset, scene_seed
from training.synthetic.scene import Scene, SceneConfig, generate_scene
from training.synthetic.writer import write_cornell, write_jacquard

__all__ = ["Scene", "SceneConfig", "generate_scene", "generate_dataset", "scene_seed", "write_cornell", "write_jacquard"]
