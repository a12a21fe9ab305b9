"""How armadillo_nonmanifold.obj (0.987: 197 vertices, 2 non-manifold edges, 2 duplicate faces,
an opening) and armadillo_nonmanifold_small.obj (0.994: 92 vertices, 1 non-manifold edge) were made
from ../shared/data/3d/armadillo_mesh.obj (CageModeler, MIT). Needs fast-simplification (MIT, not a
vbc dependency): python tests/data/make_armadillo_nonmanifold.py OUT.obj TARGET_REDUCTION
The loop below prints, per target reduction, vertices, faces and (non-manifold, boundary) edges."""
import sys
from pathlib import Path

import fast_simplification
import numpy as np

def read_obj(p):
    V=[];F=[]
    for ln in open(p):
        t=ln.split()
        if not t: continue
        if t[0]=="v": V.append([float(x) for x in t[1:4]])
        elif t[0]=="f": F.append([int(x.split("/")[0])-1 for x in t[1:4]])
    return np.array(V),np.array(F)
V, F = read_obj(Path(__file__).resolve().parents[3] / "shared/data/3d/armadillo_mesh.obj")
def nm(F):
    E=np.sort(np.concatenate([F[:,[0,1]],F[:,[1,2]],F[:,[2,0]]]),1)
    u,c=np.unique(E,axis=0,return_counts=True); return (c>2).sum(),(c==1).sum()
for target in np.linspace(0.975,0.995,21):
    Vd,Fd=fast_simplification.simplify(V.astype(np.float32),F.astype(np.int32),target_reduction=float(target))
    used=np.unique(Fd)
    print(round(target,4), len(Vd), len(used), len(Fd), nm(Fd))
Vd,Fd=fast_simplification.simplify(V.astype(np.float32),F.astype(np.int32),target_reduction=float(sys.argv[2]))
with open(sys.argv[1],"w") as fh:
    fh.write("# armadillo_mesh.obj (CageModeler, MIT) decimated with fast-simplification, target_reduction %s: see tests/data/CREDITS.md\n" % sys.argv[2])
    for v in Vd: fh.write("v %.6g %.6g %.6g\n"%tuple(v))
    for f in Fd: fh.write("f %d %d %d\n"%tuple(f+1))
