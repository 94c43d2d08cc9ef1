#!/usr/bin/env python3
"""Reference values of crates/metrics/tests/report.rs: its synthetic two-class validation set
(the same LCG, the same f32 roundings) evaluated by pycocotools' COCOeval (the 12 numbers)
and by ultralytics' `ap_per_class` rules for P/R/F1 at the best smoothed-F1 confidence
(written out below, on COCOeval's IoU-0.5 matches, as citrus' metrics/ap.rs documents).

Not part of CI (report.rs holds the printed values). To rerun:

    pip install pycocotools numpy
    python3 crates/metrics/tests/pycocotools/report_synthetic.py   # writes gt.json, dt.json here
"""
import json, numpy as np
M=2**64
class Lcg:
    def __init__(s,v): s.v=v
    def next(s):
        s.v=(s.v*6364136223846793005+1442695040888963407)%M
        return (s.v>>11)/float(1<<53)
f32=lambda v: float(np.float32(v))
rng=Lcg(7)
images=[];anns=[];dets=[]
aid=1
for img in range(40):
    images.append({"id":img+1,"width":700,"height":600})
    gts=[];ds=[]
    for _ in range(int(rng.next()*6.0)):
        cls=1 if rng.next()<0.4 else 0
        s=10.0+rng.next()*150.0
        x,y=rng.next()*500.0,rng.next()*400.0
        b=[x,y,x+s,y+s*(0.8+0.4*rng.next())]
        gts.append(([f32(v) for v in b],cls))
        if rng.next()<0.85:
            j=s*0.15*(rng.next()-0.5)
            dcls=cls if rng.next()<0.95 else 1-cls
            bb=[b[0]+j,b[1]-j,b[2]+j,b[3]]
            ds.append(([f32(v) for v in bb],f32(0.3+0.7*rng.next()),dcls))
    for _ in range(int(rng.next()*3.0)):
        x,y=rng.next()*500.0,rng.next()*400.0
        bb=[x,y,x+40.0,y+40.0]
        score=f32(0.6*rng.next())
        c=1 if rng.next()<0.5 else 0
        ds.append(([f32(v) for v in bb],score,c))
    for b,c in gts:
        w,h=max(b[2]-b[0],0),max(b[3]-b[1],0)
        anns.append({"id":aid,"image_id":img+1,"category_id":c+1,"bbox":[b[0],b[1],w,h],"area":w*h,"iscrowd":0}); aid+=1
    for b,sc,c in ds:
        w,h=max(b[2]-b[0],0),max(b[3]-b[1],0)
        dets.append({"image_id":img+1,"category_id":c+1,"bbox":[b[0],b[1],w,h],"score":sc})
gt={"images":images,"annotations":anns,"categories":[{"id":1,"name":"orange"},{"id":2,"name":"lemon"}]}
json.dump(gt,open("gt.json","w")); json.dump(dets,open("dt.json","w"))
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval
import contextlib,io
g=COCO("gt.json"); d=g.loadRes("dt.json")
e=COCOeval(g,d,"bbox"); e.evaluate(); e.accumulate(); e.summarize()
print(repr(list(map(float,e.stats))))
print(len(anns),len(dets))

def smooth(y, f=0.05):
    nf = round(len(y) * f * 2) // 2 + 1
    p = np.ones(nf // 2)
    yp = np.concatenate((p * y[0], y, p * y[-1]), 0)
    return np.convolve(yp, np.ones(nf) / nf, mode="valid")
tp=[];conf=[];pcls=[]
for ei in e.evalImgs:
    if ei is None or ei['aRng']!=[0,1e10] or ei['maxDet']!=100: continue
    for k,did in enumerate(ei['dtIds']):
        if ei['dtIgnore'][0][k]: continue
        tp.append(ei['dtMatches'][0][k]>0); conf.append(ei['dtScores'][k]); pcls.append(ei['category_id'])
tp=np.array(tp,float);conf=np.array(conf);pcls=np.array(pcls)
tcls=np.array([a['category_id'] for a in anns])
i=np.argsort(-conf,kind='stable'); tp,conf,pcls=tp[i],conf[i],pcls[i]
uc,nt=np.unique(tcls,return_counts=True)
x=np.linspace(0,1,1000); eps=1e-16
P=np.zeros((len(uc),1000));R=np.zeros((len(uc),1000))
for ci,c in enumerate(uc):
    m=pcls==c
    fpc=(1-tp[m]).cumsum();tpc=tp[m].cumsum()
    rec=tpc/(nt[ci]+eps); R[ci]=np.interp(-x,-conf[m],rec,left=0)
    pre=tpc/(tpc+fpc); P[ci]=np.interp(-x,-conf[m],pre,left=1)
F=2*P*R/(P+R+eps)
bi=smooth(F.mean(0),0.1).argmax()
print("P",repr(P[:,bi].mean()),"R",repr(R[:,bi].mean()),"F1",repr(F[:,bi].mean()),"conf",repr(x[bi]), "per-class ap50", [float(np.mean([v for v in e.eval['precision'][0,:,k,0,2] ])) for k in range(2)])
