"""The Ray launcher: one Ray task per job, ``num_cpus`` each, results gathered in order."""

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, configure_log, filter_overrides, run_job, setup_globals
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf, open_dict

log = logging.getLogger(__name__)


@dataclass
class RayLauncherConf:
    _target_: str = "hydra_plugins.torchrl_teleop_ray_launcher.ray_launcher.RayLauncher"
    address: Optional[str] = None  # None: ray.init() on this machine; "auto" or ray://host:port: a cluster
    num_cpus: float = 1  # CPUs reserved per job (match run.threads)
    init_kwargs: Dict[str, Any] = field(default_factory=dict)  # more ray.init() arguments
    shutdown: bool = True  # ray.shutdown() after the sweep when this launcher started Ray


ConfigStore.instance().store(group="hydra/launcher", name="ray", node=RayLauncherConf, provider="torchrl_teleop")


def _execute_job(idx: int, overrides: Sequence[str], hydra_context: HydraContext, config: DictConfig,
                 task_function: TaskFunction, singleton_state: Dict[Any, Any]) -> JobReturn:
    setup_globals()
    Singleton.set_state(singleton_state)
    sweep_config = hydra_context.config_loader.load_sweep_config(config, list(overrides))
    with open_dict(sweep_config):
        sweep_config.hydra.job.id = f"{sweep_config.hydra.job.name}_{idx}"
        sweep_config.hydra.job.num = idx
    HydraConfig.instance().set_config(sweep_config)
    return run_job(hydra_context=hydra_context, config=sweep_config, task_function=task_function,
                   job_dir_key="hydra.sweep.dir", job_subdir_key="hydra.sweep.subdir")


class RayLauncher(Launcher):
    def __init__(self, address: Optional[str] = None, num_cpus: float = 1, init_kwargs: Optional[dict] = None,
                 shutdown: bool = True) -> None:
        self.address, self.num_cpus, self.shutdown = address, num_cpus, shutdown
        self.init_kwargs = dict(init_kwargs or {})
        self.config: Optional[DictConfig] = None
        self.task_function: Optional[TaskFunction] = None
        self.hydra_context: Optional[HydraContext] = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.config, self.hydra_context, self.task_function = config, hydra_context, task_function

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        import ray

        setup_globals()
        assert self.config is not None and self.task_function is not None and self.hydra_context is not None
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        sweep_dir = Path(str(self.config.hydra.sweep.dir))
        sweep_dir.mkdir(parents=True, exist_ok=True)
        started = False
        if not ray.is_initialized():
            kwargs = OmegaConf.to_container(OmegaConf.create(self.init_kwargs), resolve=True)
            ray.init(address=self.address, **kwargs)
            started = True
        log.info(f"Ray launcher: {len(job_overrides)} jobs, {self.num_cpus} CPU each, sweep output dir: {sweep_dir}")
        for idx, overrides in enumerate(job_overrides):
            log.info(f"\t#{initial_job_idx + idx} : {' '.join(filter_overrides(overrides))}")
        remote = ray.remote(num_cpus=self.num_cpus)(_execute_job)
        state = Singleton.get_state()
        refs = [remote.remote(initial_job_idx + idx, list(overrides), self.hydra_context, self.config,
                              self.task_function, state) for idx, overrides in enumerate(job_overrides)]
        try:
            runs: List[JobReturn] = ray.get(refs)
        finally:
            if started and self.shutdown:
                ray.shutdown()
        return runs
