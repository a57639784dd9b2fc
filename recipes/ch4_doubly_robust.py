"""Chapter 4: DDPG / TD3 with and without the doubly-robust critic target, over seeds.

    python recipes/ch4_doubly_robust.py env.id=InvertedPendulum-v5 trainer.total_steps=50000
    python recipes/ch4_doubly_robust.py env.id=Hopper-v5 'only=[td3,dr_td3_q_only]'   # a subset of the variants

Writes runs/doubly_robust/<env>/<variant>/seed_<k>/eval.csv and a summary.json.
"""
import hydra

from airl_torchrl.experiment import job_config, train_variants


@hydra.main(config_path="pkg://airl_torchrl.configs", config_name="doubly_robust", version_base="1.3")
def main(cfg):
    train_variants(job_config(cfg))


if __name__ == "__main__":
    main()
