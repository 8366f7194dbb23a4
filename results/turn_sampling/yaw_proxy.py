# How well does an image-only measure find the turning pairs? Phase correlation and the median
# of a dense optical flow against the true yaw, on the first three drives of a dataset made by
# results/motion_code_collapse/dev_cameras.py (README.md of this folder has the figures).
#   .venv/bin/python results/turn_sampling/yaw_proxy.py data/camera_narrow_dev
import numpy as np, json, cv2, glob, time, sys
root=sys.argv[1]
m=json.load(open(f'{root}/meta.json'))
for W,H in [(256,64),(512,128)]:
  t0=time.time(); res={k:[] for k in ['all','centre','phase']}; ally=[]
  for d in m['drives'][:3]:
    P=np.loadtxt(f"{root}/gt/{d['name']}/poses.txt").reshape(-1,3,4)
    ims=sorted(glob.glob(f"{root}/raw/{d['name'][:10]}/{d['name']}/image_02/data/*.png"))
    g=[cv2.resize(cv2.cvtColor(cv2.imread(p),cv2.COLOR_BGR2GRAY),(W,H),interpolation=cv2.INTER_AREA).astype(np.float32) for p in ims]
    win=cv2.createHanningWindow((W,H),cv2.CV_32F)
    for i in range(1,len(g)):
        fl=cv2.calcOpticalFlowFarneback(g[i].astype(np.uint8),g[i-1].astype(np.uint8),None,0.5,4,15,3,5,1.1,0)
        res['all'].append(np.median(fl[...,0]))
        res['centre'].append(np.median(fl[:, W//3:2*W//3, 0]))
        res['phase'].append(cv2.phaseCorrelate(g[i],g[i-1],win)[0][0])
        R=P[i][:,:3].T@P[i-1][:,:3]; ally.append(np.arctan2(R[0,2],R[2,2]))
  y=np.array(ally); n=len(y)
  for k,v in res.items():
    u=np.array(v); top=np.argsort(-np.abs(u))[:n*3//10]
    print(W,k,"corr %.2f slope %.0f share %.2f"%(np.corrcoef(u,y)[0,1], np.polyfit(y,u,1)[0], (y[top]**2).sum()/(y**2).sum()))
  print("oracle %.2f"%(np.sort(y**2)[::-1][:n*3//10].sum()/(y**2).sum()), "ms/pair", (time.time()-t0)/n*1e3)
