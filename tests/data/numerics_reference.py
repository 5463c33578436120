# Independent high-precision values of the uncertainty-toolbox metrics for extreme finite rows (mpmath, 60
# digits), printed; tests/it/numerics.rs quotes them.
# Definitions as in uncertainty-toolbox (metrics_calibration.py, metrics_scoring_rule.py); levels are numpy's f64
# linspace values, taken exactly.
import mpmath as mp
import sys
class np:
    @staticmethod
    def linspace(a,b,n):
        # numpy.linspace for scalars: start + i*step in f64, last = stop exactly
        d=(b-a)/(n-1)
        return [a+i*d if i<n-1 else b for i in range(n)]
mp.mp.dps = 60
def ppf(p): return mp.sqrt(2)*mp.erfinv(2*mp.mpf(p)-1)
def cdf(z): return mp.ncdf(z)
def pdf(z): return mp.npdf(z)
def metrics(rows):
    P=[mp.mpf(r[0]) for r in rows]; S=[mp.mpf(r[1]) for r in rows]; Y=[mp.mpf(r[2]) for r in rows]; n=len(rows)
    out={}
    out['sharpness']=mp.sqrt(sum(s*s for s in S)/n)
    out['nll']=sum(mp.log(2*mp.pi)/2+mp.log(s)+((p-y)/s)**2/2 for p,s,y in zip(P,S,Y))/n
    def g(z):
        # beyond |z| = 1e3 the omitted 2φ(z) − 2|z|Φ(−|z|) is below e^(−5e5), far under 60 digits
        if abs(z) > 1000: return abs(z)-1/mp.sqrt(mp.pi)
        return z*(2*cdf(z)-1)+2*pdf(z)-1/mp.sqrt(mp.pi)
    out['crps']=sum(s*g((y-p)/s) for p,s,y in zip(P,S,Y))/n
    qs=np.linspace(0.01,0.99,99)
    tot=0
    for q in qs:
        q=mp.mpf(float(q)); k=ppf(q)
        tot+=sum(((1 if (p+s*k)>=y else 0)-q)*((p+s*k)-y) for p,s,y in zip(P,S,Y))/n
    out['check']=tot/len(qs)
    tot=0
    for pp in qs:
        pp=mp.mpf(float(pp)); kl=ppf(mp.mpf(0.5)-pp/2); ku=ppf(mp.mpf(0.5)+pp/2); w=2/(1-pp)
        t=0
        for p,s,y in zip(P,S,Y):
            l=p+s*kl; u=p+s*ku
            t+=(u-l)+w*(l-y)*(1 if l>y else 0)+w*(y-u)*(1 if y>u else 0)
        tot+=t/n
    out['interval']=tot/len(qs)
    # calibration (interval proportions, 100 bins): r/s with r = pred - true
    z=[(p-y)/s for p,s,y in zip(P,S,Y)]
    exp=np.linspace(0,1,100)
    obs=[]
    for e in exp:
        e=float(e)
        if e==1.0: hi=mp.inf; lo=-mp.inf
        elif e==0.0: hi=mp.mpf(0); lo=mp.mpf(0)
        else: hi=ppf(0.5+e/2); lo=ppf(0.5-e/2)
        obs.append(sum(1 for v in z if lo<=v<=hi)/mp.mpf(n))
    E=[mp.mpf(float(e)) for e in exp]
    out['rms_cal']=mp.sqrt(sum((a-b)**2 for a,b in zip(E,obs))/len(E))
    out['ma_cal']=sum(abs(a-b) for a,b in zip(E,obs))/len(E)
    return out, obs
F64MAX=mp.mpf(sys.float_info.max)
for rows in ([(1,1e-300,2.0)],[(1e308,1.0,-1e308)],[(1.0,1e308,2.0)]):
    out,obs=metrics(rows)
    print(rows)
    for k,v in out.items():
        print(f"  {k:10s} {mp.nstr(v,20):>30s}  {'BEYOND f64' if abs(v)>F64MAX else repr(float(v))}")
    print("  observed distinct:", sorted(set(float(o) for o in obs)))
