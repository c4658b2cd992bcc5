/* The tree interior point's factorisation (msmpc.solvers._tree_kernels._factor) in C, for
 * benchmarks/tree_kernel_c.py only: the same loops over the batched layout, restrict pointers.
 * Not shipped: msmpc's kernels are numba's. */
#include <stdint.h>
#include <math.h>
#include <string.h>
typedef int64_t i64;
#define R restrict
static void blocks(i64 nb, const i64*R ns, const i64*R bk, const i64*R off_M, const double*R Hb,
                   i64 nbM, const i64*R bM, const double*R W_b, double delta, double*R M){
  for(i64 b=0;b<nb;b++){ i64 s=ns[b],k=bk[b],base=off_M[b];
    double*R Mb=M+base; const double*R Hv=Hb+base;
    for(i64 i=0;i<k;i++){ for(i64 j=0;j<=i;j++){ double*R o=Mb+(i*k+j)*s; const double*R h=Hv+(i*k+j)*s; for(i64 t=0;t<s;t++) o[t]=h[t];}
      double*R o=Mb+(i*k+i)*s; for(i64 t=0;t<s;t++) o[t]+=delta; } }
  for(i64 j=0;j<nbM;j++) M[bM[j]]+=W_b[j];
}
static int cholesky(double*R Mb, i64 nx, i64 k, i64 s, double*R acc){
  int bad=0;
#define MB(i,j) (Mb+((i)*k+(j))*s)
  for(i64 i=nx;i<k;i++){
    for(i64 j=nx;j<i;j++){ double*R a=acc; const double*R x=MB(i,j); for(i64 t=0;t<s;t++) a[t]=x[t];
      for(i64 m=nx;m<j;m++){ const double*R p=MB(i,m),*R q=MB(j,m); for(i64 t=0;t<s;t++) a[t]-=p[t]*q[t]; }
      double*R o=MB(i,j); const double*R d=MB(j,j); for(i64 t=0;t<s;t++) o[t]=a[t]/d[t]; }
    { double*R a=acc; const double*R x=MB(i,i); for(i64 t=0;t<s;t++) a[t]=x[t];
      for(i64 m=nx;m<i;m++){ const double*R p=MB(i,m); for(i64 t=0;t<s;t++) a[t]-=p[t]*p[t]; }
      double*R o=MB(i,i); for(i64 t=0;t<s;t++){ double v=a[t]; if(v<=1e-300){bad=1; v=1e-300;} o[t]=sqrt(v);} }
  }
  for(i64 i=nx;i<k;i++){
    for(i64 m=nx;m<i;m++) for(i64 j=0;j<nx;j++){ double*R o=MB(i,j); const double*R p=MB(i,m),*R q=MB(m,j); for(i64 t=0;t<s;t++) o[t]-=p[t]*q[t]; }
    { const double*R d=MB(i,i); for(i64 t=0;t<s;t++) acc[t]=1.0/d[t]; }
    for(i64 j=0;j<nx;j++){ double*R o=MB(i,j); for(i64 t=0;t<s;t++) o[t]*=acc[t]; }
  }
  return bad;
}
static void schur(const double*R Mb, double*R Pb, i64 nx, i64 k, i64 s){
  for(i64 i=0;i<nx;i++) for(i64 j=0;j<=i;j++){ double*R o=Pb+(i*nx+j)*s; const double*R x=MB(i,j); for(i64 t=0;t<s;t++) o[t]=x[t]; }
  for(i64 m=nx;m<k;m++) for(i64 i=0;i<nx;i++) for(i64 j=0;j<=i;j++){ double*R o=Pb+(i*nx+j)*s; const double*R p=MB(m,i),*R q=MB(m,j); for(i64 t=0;t<s;t++) o[t]-=p[t]*q[t]; }
  for(i64 i=0;i<nx;i++) for(i64 j=0;j<i;j++){ double*R o=Pb+(j*nx+i)*s; const double*R x=Pb+(i*nx+j)*s; for(i64 t=0;t<s;t++) o[t]=x[t]; }
}
static void push_up(i64 b, const i64*R start,const i64*R ns,const i64*R bnx,const i64*R bkp,const i64*R off_M,const i64*R off_E,const i64*R off_em,
  const i64*R pb,const i64*R pl,const int8_t*R direct,const double*R Eb,const int8_t*R Em, const double*R Pb, double*R M, double*R S, double*R Q){
  i64 s=ns[b],nx=bnx[b],kp=bkp[b],n0=start[b];
  const double*R Ev=Eb+off_E[b]; const int8_t*R mask=Em+off_em[b];
  memset(S,0,sizeof(double)*nx*kp*s);
  for(i64 m=0;m<nx;m++) for(i64 j=0;j<kp;j++) if(mask[m*kp+j]){ const double*R e=Ev+(m*kp+j)*s;
    for(i64 i=0;i<nx;i++){ double*R o=S+(i*kp+j)*s; const double*R p=Pb+(i*nx+m)*s; for(i64 t=0;t<s;t++) o[t]+=p[t]*e[t]; } }
  for(i64 a=0;a<kp;a++) for(i64 j=0;j<=a;j++){ double*R o=Q+(a*kp+j)*s; for(i64 t=0;t<s;t++) o[t]=0.0; }
  for(i64 m=0;m<nx;m++) for(i64 a=0;a<kp;a++) if(mask[m*kp+a]){ const double*R e=Ev+(m*kp+a)*s;
    for(i64 j=0;j<=a;j++){ double*R o=Q+(a*kp+j)*s; const double*R x=S+(m*kp+j)*s; for(i64 t=0;t<s;t++) o[t]+=e[t]*x[t]; } }
  i64 p0=pb[n0];
  if(direct[b]){ double*R Mp=M+off_M[p0];
    for(i64 a=0;a<kp;a++) for(i64 j=0;j<=a;j++){ double*R o=Mp+(a*kp+j)*s; const double*R x=Q+(a*kp+j)*s; for(i64 t=0;t<s;t++) o[t]+=x[t]; }
    return; }
  for(i64 t=s-1;t>=0;t--){ i64 q=pb[n0+t]; i64 ps=ns[q], pbase=off_M[q]+pl[n0+t];
    for(i64 a=0;a<kp;a++) for(i64 j=0;j<=a;j++) M[pbase+(a*kp+j)*ps]+=Q[(a*kp+j)*s+t]; }
}
int factor(i64 nb, const i64* start,const i64* ns,const i64* bk,const i64* bnx,const i64* bkp,const i64* off_M,const i64* off_P,const i64* off_E,const i64* off_em,
  const i64* pb,const i64* pl,const int8_t* direct,const double* Hb,const double* Eb,const int8_t* Em,i64 nbM,const i64* bM,const double* W_b,double delta,
  double* M,double* Pm,double* S,double* Q,double* acc){
  blocks(nb,ns,bk,off_M,Hb,nbM,bM,W_b,delta,M);
  int bad=0;
  for(i64 b=nb-1;b>=0;b--){ i64 s=ns[b],k=bk[b],nx=bnx[b]; double* Mb=M+off_M[b];
    bad|=cholesky(Mb,nx,k,s,acc); double* Pb=Pm+off_P[b]; schur(Mb,Pb,nx,k,s);
    if(bkp[b]>0) push_up(b,start,ns,bnx,bkp,off_M,off_E,off_em,pb,pl,direct,Eb,Em,Pb,M,S,Q); }
  return bad;
}
