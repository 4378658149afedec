"""Make tests/study/data/schema1.db: a store written by schema 1 (kept so later versions must open it)."""
import sqlite3, sys
from mixtune.study import Study, parse_config
import tomllib
from mixtune.study import TEMPLATE
from mixtune.plants import make_plant



def main():
    cfg = tomllib.loads(TEMPLATE)
    cfg["model"]["n_mc"] = 50
    config = parse_config(cfg)
    path = sys.argv[1]
    plant = make_plant("prototype", random_state=7)
    st = Study.create(path, config, seed=11)
    e = st.ask(); st.tell(e.id, e.u, plant.identify(e.u), recommend=False)
    e = st.ask(); st.cancel(e.id)
    e = st.ask(); tr = plant.run(config.problem().policy, e.theta, e.n_samples, e.reference); st.tell(e.id, tr.u, tr.y, recommend=False)
    e = st.ask()  # left pending
    print(st.status(with_best=False))
    st.close()
    c = sqlite3.connect(path); c.execute("PRAGMA journal_mode=DELETE"); c.close()


if __name__ == "__main__":
    main()
