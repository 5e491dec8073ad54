"""torchrl's SACTrainer runs BSACLoss unchanged, logging included."""

import warnings

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import RewardSum
from torchrl.objectives import SoftUpdate
from torchrl.record.loggers import CSVLogger

from torchrl_teleop.env_factory import DelayConfig, make_env
from torchrl_teleop.modules import make_actor, make_critic
from torchrl_teleop.objectives import BSACLoss

SACTrainer = pytest.importorskip("torchrl.trainers.algorithms").SACTrainer


def test_sac_trainer_runs_bsac(tmp_path):
    torch.manual_seed(0)
    env = make_env("bsac", DelayConfig(delay=2), num_envs=2, seed=0)
    env.append_transform(RewardSum())  # the episode return SACTrainer logs ("reward_sum")
    spec = env.action_spec_unbatched
    actor = make_actor("augmented", env.observation_spec["augmented"].shape[-1], spec, hidden=(16, 16))
    loss = BSACLoss(actor, make_critic(env.observation_spec["belief"].shape[-1], spec.shape[-1], hidden=(16, 16)),
                    action_spec=spec)
    before = {k: v.clone() for k, v in loss.state_dict().items()}
    keys_before = loss.in_keys
    collector = Collector(env, actor, frames_per_batch=20, total_frames=60)
    logger = CSVLogger("bsac", log_dir=str(tmp_path))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "SACTrainer is experimental"
        trainer = SACTrainer(
            collector=collector,
            total_frames=60,
            frame_skip=1,
            optim_steps_per_batch=2,
            loss_module=loss,
            optimizer=torch.optim.Adam(loss.parameters(), lr=1e-3),
            replay_buffer=ReplayBuffer(storage=LazyTensorStorage(100), batch_size=8),
            target_net_updater=SoftUpdate(loss, tau=0.05),
            logger=logger,
            log_interval=20,
            progress_bar=False,
            save_trainer_file=None,
            episode_reward_key="episode_reward",  # RewardSum's default out_key
        )
    # SACTrainer's set_keys(reward=, done=, terminated=, action=) keeps BSAC's tuple
    assert loss.in_keys == keys_before
    assert loss.tensor_keys.applied_action == "applied_action"
    trainer.train()
    after = loss.state_dict()
    changed = [k for k in before if not torch.equal(before[k], after[k])]
    assert any(k.startswith("actor_network") for k in changed)
    assert any(k.startswith("qvalue_network") for k in changed)
    assert any(k.startswith("target_qvalue_network") for k in changed)  # the soft update ran
    logged = {p.stem for p in (tmp_path / "bsac" / "scalars").glob("*.csv")}
    assert {"loss_actor", "loss_qvalue", "loss_alpha"} <= logged, logged
    collector.shutdown()
