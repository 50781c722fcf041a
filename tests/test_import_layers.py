"""The layers' imports point one way (read from the source with ast, lazy imports included), and each layer loads
where the other layers' dependencies are missing: the policy without MuJoCo (a training box, a robot computer), the
scene and its gymnasium env without LeRobot. Each loading check runs in a fresh interpreter whose import system
raises ModuleNotFoundError for the blocked package, exactly what an absent install gives."""

import ast
import os
import subprocess
import sys
import textwrap
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# the layers, lowest first (docs/DESIGN.md): a module may import its own layer and those below it, never one above
LAYERS = (
    (
        "base",
        (
            "lerobot_lhi",
            "lerobot_lhi.contract",
            "lerobot_lhi.errors",
            "lerobot_lhi.interrupts",
            "lerobot_lhi.lerobot_compat",
        ),
    ),
    ("scene", ("lerobot_lhi.scene", "lerobot_lhi.env")),
    ("operators", ("lerobot_lhi.operators",)),
    ("robots", ("lerobot_lhi.robots",)),
    ("recording", ("lerobot_lhi.recording",)),
    ("policy", ("lerobot_lhi.policy",)),
    ("experiments", ("lerobot_lhi.experiments",)),
    ("cli", ("lerobot_lhi.cli",)),
)
# the policy knows the dataset only by the contract's names: of ours it imports the base layer alone
POLICY_MAY_IMPORT = ("base", "policy")
# import cycles tolerated for now, each a set of modules (none: keep it so)
KNOWN_CYCLES: list[set[str]] = []


def import_graph(root: Path) -> dict[str, set[str]]:
    """Module -> the modules of the package at ``root`` it imports, anywhere in its source (a function's lazy import
    too); ``from a import b`` counts as importing ``a.b`` when that is a module."""
    files = {
        ".".join(f.relative_to(root.parent).with_suffix("").parts).removesuffix(".__init__"): f
        for f in root.rglob("*.py")
    }
    graph = {}
    for mod, f in files.items():
        pkg = mod if f.name == "__init__.py" else mod.rpartition(".")[0]
        found = set()
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(node, ast.Import):
                found |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parts = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                    base = ".".join(parts + ([node.module] if node.module else []))
                found |= {base} | {f"{base}.{a.name}" for a in node.names}
        graph[mod] = {m for m in found if m in files and m != mod}
    return graph


def layer_of(module: str) -> int:
    matches = [
        (len(prefix), i)
        for i, (_, prefixes) in enumerate(LAYERS)
        for prefix in prefixes
        if module == prefix or module.startswith(prefix + ".")
    ]
    assert matches, f"{module} belongs to no layer: add it to LAYERS"
    return max(matches)[1]


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    bad = []
    for mod, imported in sorted(graph.items()):
        for dep in sorted(imported):
            lo, hi = layer_of(mod), layer_of(dep)
            policy_reach = LAYERS[lo][0] == "policy" and LAYERS[hi][0] not in POLICY_MAY_IMPORT
            if hi > lo or policy_reach:
                bad.append(f"{mod} ({LAYERS[lo][0]}) imports {dep} ({LAYERS[hi][0]})")
    return bad


def cycles(graph: dict[str, set[str]]) -> list[set[str]]:
    """The import cycles: strongly connected sets of more than one module (Tarjan)."""
    index, low, stack, out = {}, {}, [], []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            scc = set()
            while not scc or w != v:
                w = stack.pop()
                scc.add(w)
            if len(scc) > 1:
                out.append(scc)

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_imports_point_down_the_layers():
    assert upward_imports(import_graph(REPO / "lerobot_lhi")) == []


def test_no_import_cycle_but_the_known_one():
    assert sorted(map(sorted, cycles(import_graph(REPO / "lerobot_lhi")))) == sorted(
        map(sorted, KNOWN_CYCLES)
    )


def test_the_layer_check_bites(tmp_path):
    """An upward import, lazy or relative, a policy reaching into the scene and a cycle are all found."""
    pkg = tmp_path / "lerobot_lhi"
    sources = {
        "__init__.py": "",
        "contract.py": "",
        "scene/__init__.py": "",
        "recording/__init__.py": "",
        "policy/__init__.py": "",
        "scene/world.py": "def f():\n    from lerobot_lhi.recording import record\n",
        "recording/record.py": "from . import writer\n",
        "recording/writer.py": "import lerobot_lhi.recording.record\n",
        "policy/model.py": "from lerobot_lhi.contract import X\nfrom ..scene import world\n",
    }
    for name, text in sources.items():
        (pkg / name).parent.mkdir(parents=True, exist_ok=True)
        (pkg / name).write_text(text)
    graph = import_graph(pkg)
    assert upward_imports(graph) == [
        "lerobot_lhi.policy.model (policy) imports lerobot_lhi.scene (scene)",
        "lerobot_lhi.policy.model (policy) imports lerobot_lhi.scene.world (scene)",
        "lerobot_lhi.scene.world (scene) imports lerobot_lhi.recording (recording)",
        "lerobot_lhi.scene.world (scene) imports lerobot_lhi.recording.record (recording)",
    ]
    assert cycles(graph) == [{"lerobot_lhi.recording.record", "lerobot_lhi.recording.writer"}]


_BLOCK = """
import sys

class _Absent:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {blocked!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)

sys.meta_path.insert(0, _Absent())
"""


def _run_without(blocked: set[str], code: str) -> str:
    src = _BLOCK.format(blocked=blocked) + textwrap.dedent(code)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, "-c", src], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def test_the_block_itself_bites():
    """The hook really makes a package unimportable (else the tests below would prove nothing)."""
    out = _run_without(
        {"mujoco"},
        """
        try:
            import lerobot_lhi.scene.world
        except ModuleNotFoundError as e:
            print("blocked", e.name)
    """,
    )
    assert out.strip() == "blocked mujoco"


def test_policy_trains_and_acts_without_mujoco():
    out = _run_without(
        {"mujoco"},
        """
        import sys
        import torch
        from lerobot.configs.types import FeatureType, PolicyFeature

        from lerobot_lhi.policy.configuration_lhi import LHIConfig
        from lerobot_lhi.policy.modeling_lhi import LHIPolicy

        img = PolicyFeature(type=FeatureType.VISUAL, shape=(3, 64, 64))
        cfg = LHIConfig(device="cpu", input_features={"observation.images.left": img, "observation.images.right": img},
                        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(3,))})
        policy = LHIPolicy(cfg)
        batch = {"observation.images.left": torch.rand(2, 3, 64, 64), "observation.images.right": torch.rand(2, 3, 64, 64),
                 "action": torch.zeros(2, 3)}
        loss, _ = policy.forward(batch)
        loss.backward()
        assert policy.select_action(batch).shape == (2, 3)
        ours = sorted(m for m in sys.modules if m.startswith(("lerobot_lhi.scene", "lerobot_lhi.env", "lerobot_lhi.operators")))
        print("loaded:", ours)
    """,
    )
    assert out.strip() == "loaded: []"


def test_discovery_registers_policy_and_hardware_without_mujoco():
    out = _run_without(
        {"mujoco"},
        """
        import sys
        from lerobot.cameras.configs import CameraConfig
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.robots.config import RobotConfig
        from lerobot.teleoperators.config import TeleoperatorConfig
        from lerobot.utils.import_utils import register_third_party_plugins

        from lerobot.envs.configs import EnvConfig

        register_third_party_plugins()  # what lerobot-train / lerobot-record run first: imports lerobot_policy_lhi
        print("lerobot_policy_lhi" in sys.modules, "lhi" in PreTrainedConfig.get_known_choices(),
              "lhi_xarm6" in RobotConfig.get_known_choices(), "geomagic_touch" in TeleoperatorConfig.get_known_choices(),
              "zed_mini" in CameraConfig.get_known_choices(), "wire_insertion" in EnvConfig.get_known_choices())
    """,
    )
    assert out.split() == ["True"] * 6  # the scene's EnvConfig registers too: only gym.make loads MuJoCo


def test_discovery_registers_everything_with_mujoco():
    out = _run_without(
        set(),
        """
        import gymnasium as gym
        from lerobot.envs.configs import EnvConfig
        from lerobot.robots.config import RobotConfig
        from lerobot.teleoperators.config import TeleoperatorConfig
        from lerobot.utils.import_utils import register_third_party_plugins

        register_third_party_plugins()
        print("wire_insertion" in EnvConfig.get_known_choices(), "lerobot_lhi/WireInsertion-v0" in gym.registry,
              "lhi_sim_wire" in RobotConfig.get_known_choices(), "lhi_sim_oracle" in TeleoperatorConfig.get_known_choices())
    """,
    )
    assert out.split() == ["True"] * 4


def test_scene_and_gym_env_run_without_lerobot():
    out = _run_without(
        {"lerobot"},
        """
        import sys
        import gymnasium as gym
        import numpy as np

        import lerobot_lhi.scene
        from lerobot_lhi.env import GYM_ID

        env = gym.make(GYM_ID, render_images=False)
        env.reset(seed=0)
        _, _, terminated, truncated, info = env.step(np.array([5.0, 0.0, 0.0], dtype=np.float32))
        assert not (terminated or truncated) and info["failure"] is None
        print("lerobot loaded:", any(m == "lerobot" or m.startswith("lerobot.") for m in sys.modules))
    """,
    )
    assert out.strip() == "lerobot loaded: False"
