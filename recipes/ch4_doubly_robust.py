"""Chapter 4: DDPG / TD3 with and without the doubly-robust critic target, over seeds.

    python recipes/ch4_doubly_robust.py env.id=InvertedPendulum-v5 trainer.total_steps=50000
    python recipes/ch4_doubly_robust.py env.id=Hopper-v5 'only=[td3,dr_td3_q_only]'   # a subset of the variants

Writes runs/doubly_robust/<env>/<variant>/seed_<k>/eval.csv and a summary.json.
"""
from airl_torchrl.cli import hydra_main
from airl_torchrl.experiment import train_variants

main = hydra_main(config_name="doubly_robust", run=train_variants)  # a hydra app: -m, --cfg job, ... work

if __name__ == "__main__":
    main()
