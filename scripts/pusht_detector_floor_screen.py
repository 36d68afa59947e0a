#!/usr/bin/env python3
"""The deployment detector's scale floor, screened (docs/pusht/ablation.md, "Deployment
detector"): a re-implementation in numpy of wmwatch_conformal::detector::fit_detector (motion
bins on agent_motion: still, then the quartiles of the moving steps; per bin the median and
(p99 - median) / 2.326 of each score on the reference, the scale floored at FLOOR times the
pooled one; stillness as the log ratio of the bin's 1st percentile of latent_motion to the
step's; channel thresholds at alpha / J on the calibration split's per-episode maxima) with
the floor as a knob, and `merge0` (the still bin merged into the slowest moving one for the
score channels). With floor 0.5 it reproduces `wmwatch eval`'s wm_event table.

    .local/venv/bin/python scripts/pusht_detector_floor_screen.py REFERENCE_SCORES EVENTS_SCORES
"""
import json, math, sys, numpy as np
def arr(v): return np.array([np.nan if x is None else x for x in v],dtype=float)
def load(p):
    eps=json.load(open(p))['episodes']
    for e in eps: e['s']={k:arr(v) for k,v in e['scores'].items()}
    return eps
REF=[e for e in load(sys.argv[1]) if e['split']=='train' and e['label']=='nominal']
EVS=load(sys.argv[2])
CAL=[e for e in EVS if e['label']=='nominal' and e['split']=='calibration']
NOM=[e for e in EVS if e['label']=='nominal' and e['split']!='calibration']
FAIL=[e for e in EVS if e['label']=='failure']
def q(v,p):
    x=p*(len(v)-1); i=int(math.floor(x)); f=x-i
    return v[i]+f*(v[i+1]-v[i]) if i+1<len(v) else v[i]
def cthr(stats,alpha):
    n=len(stats); k=math.ceil((n+1)*(1-alpha)-1e-9)
    return np.inf if k>n else sorted(stats)[k-1]
def fit(channels, alpha=0.01, floor=0.02, merge0=False, minbin=100, spread_q=0.99):
    mv=np.sort(np.concatenate([e['s']['agent_motion'][np.isfinite(e['s']['agent_motion'])] for e in REF]))
    mv=mv[mv>0]; edges=[0.0]+[q(mv,p) for p in (0.25,0.5,0.75)]
    edges=np.array(edges)
    def binof(m): 
        b=np.where(np.isnan(m),0,(m[:,None]>edges[None,:]).sum(1))
        return b
    for e in REF+EVS: e['bin']=binof(e['s']['agent_motion'])
    nb=len(edges)+1
    det=[]
    for c in channels:
        if c=='stillness':
            fl=[]
            for b in range(nb):
                x=np.concatenate([e['s']['latent_motion'][(e['bin']==b)&np.isfinite(e['s']['latent_motion'])] for e in REF])
                fl.append(q(np.sort(x),0.01) if len(x) else 0.0)
            det.append(('still',np.array(fl),None))
            continue
        score,how=c.rsplit(':',1)
        bins=[]
        for b in range(nb):
            bb=[b] if not (merge0 and b<=1) else [0,1]
            x=np.concatenate([e['s'][score][np.isin(e['bin'],bb)&np.isfinite(e['s'][score])] for e in REF]); bins.append(np.sort(x))
        al=np.sort(np.concatenate(bins if not merge0 else bins[1:]))
        sp=lambda v: max((q(v,spread_q)-q(v,0.5))/2.326,0)
        ca,sa=q(al,0.5),max(sp(al),1e-300)
        cen=[];sc=[]
        for v in bins:
            if len(v)<minbin: cen.append(ca); sc.append(sa)
            else: cen.append(q(v,0.5)); sc.append(max(sp(v),floor*sa))
        drift=None if how=='spike' else float(how[5:])
        det.append((score,np.array(cen),np.array(sc),drift) )
    return det
def chvals(det,e):
    out=[]
    for d in det:
        if d[0]=='still':
            m=np.maximum(e['s']['latent_motion'],0); v=np.log((d[1][e['bin']]+1e-6)/(m+1e-6))
        else:
            score,cen,sc,drift=d
            u=(e['s'][score]-cen[e['bin']])/sc[e['bin']]
            if drift is None: v=u
            else:
                acc=0; v=np.empty(len(u))
                for i,x in enumerate(u):
                    if np.isfinite(x): acc=max(0,acc+x-drift); v[i]=acc
                    else: v[i]=np.nan
        out.append(v)
    return out
def calibrate(det,alpha):
    J=len(det); mx=[[] for _ in det]
    for e in CAL:
        for k,v in enumerate(chvals(det,e)): mx[k].append(np.nanmax(v) if np.isfinite(v).any() else -np.inf)
    return [cthr(m,alpha/J) for m in mx]
def stat(det,thr,e):
    return np.nanmax(np.array([v-t for v,t in zip(chvals(det,e),thr)]),axis=0)
def raises(g,hold=20):
    r=[]; alarm=False; below=0
    for t,x in enumerate(g):
        if np.isfinite(x) and x>0:
            below=0
            if not alarm: alarm=True; r.append(t)
        elif alarm:
            below+=1
            if below>=hold: alarm=False
    return r
def report(det,thr,title):
    fa=sum(len(raises(stat(det,thr,e)))>0 for e in NOM)
    print(f'== {title} thr={[round(t,3) for t in thr]} FA {fa}/{len(NOM)} = {100*fa/len(NOM):.2f}%')
    modes={}
    for e in FAIL:
        r=raises(stat(det,thr,e)); on=e['fault_onset_step']; ev=e.get('first_evidence_step')
        post=[t for t in r if t>=on]
        m=modes.setdefault(e['fault_mode'],dict(n=0,pre=0,det=0,nev=0,detev=0,dev=[]))
        m['n']+=1; m['pre']+=any(t<on for t in r)
        if ev is not None: m['nev']+=1
        if post:
            m['det']+=1
            if ev is not None: m['detev']+=1; m['dev'].append((post[0]-ev)/10)
    print('  mode              n  pre%  det%  detEv%   medEv  p90Ev')
    for k,m in sorted(modes.items()):
        d=sorted(m['dev']); med=np.median(d) if d else np.nan; p90=d[max(0,math.ceil(0.9*len(d))-1)] if d else np.nan
        print(f"  {k:16s}{m['n']:4d} {100*m['pre']/m['n']:5.1f} {100*m['det']/m['n']:5.1f} {100*m['detev']/max(1,m['nev']):6.1f}  {med:6.1f} {p90:6.1f}")
if __name__=='__main__':
    CH=['stillness','wm_surprise:spike','wm_surprise:cusum2','wm_disagreement:cusum2']
    for kw in [dict(floor=f) for f in (0.02, 0.1, 0.25, 0.5, 0.75, 1.0)] + [dict(merge0=True), dict(merge0=True, floor=0.5)]:
        det=fit(CH,**kw); thr=calibrate(det,0.01); report(det,thr,str(kw))
